"""Joint kinematic + hand-eye on a simulated eye-in-hand cell, and plane-contact-only calibration,
against simulated ground truth (and against jc.hand_eye, which trusts the nominal flange poses)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal import kinematics
from jaxcal.lie import _se3 as se3

DEG = np.pi / 180
X_TRUE = se3.exp(jnp.array([0.3, -0.2, 1.2, 40.0, -30.0, 80.0]))  # T_flange_cam (mm)
Y_TRUE = se3.exp(jnp.array([2.9, 0.1, -0.3, 600.0, 200.0, -100.0]))  # T_base_target (mm)
CAMERA = (0.02 * DEG, 0.05)


@pytest.fixture(scope="module")
def ur5e():
    return kinematics.robot("ur5e", unit="mm")


# 49 stations: below the 50 from which hand_eye's auto noise model adds the full-covariance
# candidate, a program twice as long to compile
def _cell(m, key, only=None, n=49):
    kq, ke, kn = jax.random.split(key, 3)
    q = jc.sim.joint_configurations(kq, m, n)
    true, _ = jc.sim.robot_with_errors(ke, m, 1.0, 0.1 * DEG, only=only)
    C = se3.inverse(X_TRUE) @ se3.inverse(true.forward(q)) @ Y_TRUE
    return q, true, jc.sim.perturb_poses(kn, C, *CAMERA)


def test_kinematic_hand_eye_beats_nominal_hand_eye(ur5e):
    q, _, C = _cell(ur5e, jax.random.PRNGKey(0))
    report = kinematics.identifiability(ur5e, q, se3.inverse(C))
    # The flange frame is a convention: errors only where the data can see them, so X is unique.
    q, true, C = _cell(ur5e, jax.random.PRNGKey(1), only=report.identified)
    r = jc.kinematic_hand_eye(ur5e, q, C, setup="eye_in_hand", sigma=CAMERA)
    he = jc.hand_eye(ur5e.forward(q), C, setup="eye_in_hand", method="lm")
    rot_k, tr_k = (float(v) for v in se3.distance(r.X, X_TRUE))
    rot_h, tr_h = (float(v) for v in se3.distance(he.X, X_TRUE))
    print(
        f"X error: kinematic+hand-eye {tr_k:.4f} mm / {rot_k / DEG:.4f} deg; "
        f"hand_eye(lm) on nominal flange poses {tr_h:.4f} mm / {rot_h / DEG:.4f} deg"
    )
    assert r.status == "ok"
    assert tr_k <= 0.5 * tr_h and rot_k <= 0.5 * rot_h
    ry, ty = (float(v) for v in se3.distance(r.Y, Y_TRUE))
    assert ty < 0.5 and ry < 0.01 * DEG
    assert r.names[:6] == ("X.rx", "X.ry", "X.rz", "X.tx", "X.ty", "X.tz") and r.names[6] == "Y.rx"
    # X's 1-sigma is consistent with its error (within 5 sigma per translation axis).
    dX = np.asarray(se3.log(se3.inverse(r.X) @ X_TRUE))
    assert np.all(np.abs(dX) < 5 * np.asarray(r.std[:6]) + 1e-12)
    np.testing.assert_allclose(np.asarray(r.predict(q)), np.asarray(C), atol=1.0)


def test_plane_contacts_identify_what_they_can(ur5e):
    tool = jnp.array([10.0, 20.0, 150.0])
    scene0 = jc.sim.plane_contacts(jax.random.PRNGKey(2), ur5e, tool, per_plane=30)
    report = kinematics.identifiability(
        ur5e, scene0.q, scene0.labels, kind="plane", tool=tool + 5.0
    )
    fixed = report.fixed
    # Planes absorb the base: theta_offset1, d1; one length sets the scale; the tool point absorbs
    # the last link.
    assert {"theta_offset1", "d1", "theta_offset6", "d6", "a6", "alpha6"} <= set(fixed)
    assert "scale" in fixed["a2"]
    true, err = jc.sim.robot_with_errors(
        jax.random.PRNGKey(3), ur5e, 1.0, 0.1 * DEG, only=report.identified
    )
    scene = jc.sim.plane_contacts(jax.random.PRNGKey(4), true, tool, per_plane=30)
    r = jc.calibrate_kinematics(ur5e, scene.q, scene.labels, kind="plane", tool=tool + 5.0)
    assert r.status == "ok" and set(r.fixed) == set(fixed)
    idx = [true.parameter_names.index(nm) for nm in report.identified]
    got = np.asarray(r.model.links).ravel()[idx] - np.asarray(ur5e.links).ravel()[idx]
    np.testing.assert_allclose(got, np.asarray(err)[idx], atol=1e-8)
    np.testing.assert_allclose(np.asarray(r.tool)[:3, 3], np.asarray(tool), atol=1e-8)
    np.testing.assert_allclose(np.asarray(r.planes), np.asarray(scene.planes), atol=1e-8)
    assert float(r.rms_after[0]) < 1e-8 < 1.0 < float(r.rms_before[0])
    assert "scale" in r.summary()


def _coverage(m, n_robots, key):
    """1-sigma coverage of the identified DH errors over simulated robots (one vmapped call)."""
    B = se3.exp(jnp.array([0.1, -0.2, 2.3, 1500.0, -200.0, 300.0]))
    X = se3.exp(jnp.array([0.05, 0.1, -0.1, 10.0, 20.0, 100.0]))
    tracker = (0.002 * DEG, 0.02)
    kq, ke, kn = jax.random.split(key, 3)
    q = jc.sim.joint_configurations(kq, m, 50)
    report = kinematics.identifiability(m, q, B @ m.forward(q) @ X)
    robots, errs = jax.vmap(
        lambda k: jc.sim.robot_with_errors(k, m, 1.0, 0.1 * DEG, only=report.identified)
    )(jax.random.split(ke, n_robots))
    T = jax.vmap(lambda r, k: jc.sim.tracker_poses(k, r, q, B, X, *tracker))(
        robots, jax.random.split(kn, n_robots)
    )
    r = jax.jit(
        jax.vmap(lambda Ti: jc.calibrate_kinematics(m, q, Ti, fixed=report.fixed, sigma=tracker))
    )(T)
    idx = np.array([m.parameter_names.index(nm) for nm in report.identified])
    z = (np.asarray(r.errors) - np.asarray(errs)[:, idx]) / np.asarray(r.std)[:, 6 : 6 + len(idx)]
    assert np.all(np.asarray(r.status_code) == 0)
    return float(np.mean(np.abs(z) < 1.0)), z


@pytest.mark.slow  # one vmapped compilation (~75 s under load); the 200-robot version is slow too
def test_one_sigma_coverage_small(ur5e):
    cov, z = _coverage(ur5e, 16, jax.random.PRNGKey(8))
    print(f"1-sigma coverage over 16 robots x {z.shape[1]} parameters: {cov:.3f}")
    assert 0.60 <= cov <= 0.76


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ur5e", "puma560"])
def test_one_sigma_coverage_200_robots(name):
    cov, z = _coverage(kinematics.robot(name, unit="mm"), 200, jax.random.PRNGKey(9))
    print(f"{name}: 1-sigma coverage over 200 robots x {z.shape[1]} parameters: {cov:.3f}")
    assert 0.60 <= cov <= 0.76


# Slow (~20 s, the kinematic Jacobians' own compile): study.select_poses' D-optimality has a fast
# brute-force check of its own (tests/test_study.py).
@pytest.mark.slow
def test_d_optimal_configurations_beat_random(ur5e):
    cand = jc.sim.joint_configurations(jax.random.PRNGKey(12), ur5e, 120)
    J, names = kinematics.candidate_jacobians(ur5e, cand, sigma=(0.002 * DEG, 0.02))
    assert J.shape == (120, 6, len(names)) and "a2" in names and "d1" not in names
    sel = jc.study.select_poses(J, 12)
    chosen = np.asarray(sel.indices)

    def logdet(idx):
        Ji = np.asarray(J)[idx].reshape(-1, J.shape[-1])
        return np.linalg.slogdet(Ji.T @ Ji)[1]

    rng = np.random.default_rng(0)
    random_sets = [logdet(rng.choice(120, 12, replace=False)) for _ in range(20)]
    print(f"log det: D-optimal {logdet(chosen):.2f}, random median {np.median(random_sets):.2f}")
    assert logdet(chosen) > max(random_sets)


def test_rank_tol_must_be_in_zero_one(ur5e):
    q = np.zeros((3, 6))
    with pytest.raises(ValueError, match="candidate_jacobians: rank_tol must be in"):
        kinematics.candidate_jacobians(ur5e, q, rank_tol=1.0)
    with pytest.raises(ValueError, match="calibrate_kinematics: rank_tol must be positive"):
        kinematics.calibrate_kinematics(ur5e, q, np.tile(np.eye(4), (3, 1, 1)), rank_tol=0.0)
