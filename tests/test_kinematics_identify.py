"""Kinematic identification against simulated ground truth: noise-free recovery, the known
redundancies, noisy held-out accuracy vs the noise floor, implicit gradients vs central
differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal import kinematics
from jaxcal.kinematics._calibrate import _initial_frames
from jaxcal.lie import _se3 as se3

DEG = np.pi / 180
N = 50
B_TRUE = se3.exp(jnp.array([0.1, -0.2, 2.3, 1500.0, -200.0, 300.0]))  # T_tracker_base (mm)
X_TRUE = se3.exp(jnp.array([0.05, 0.1, -0.1, 10.0, 20.0, 100.0]))  # T_flange_tool (mm)
TRACKER = (0.002 * DEG, 0.02)  # rotation (rad), translation (mm)
# The redundancies of a 6R arm with 3 parallel middle axes in standard DH (docs/kinematics.md,
# 'Identifiability'): base absorbs d1, theta1; the tool absorbs the last link; d2, d3, d4 only count
# as a sum.
UR_REDUNDANT = {"theta_offset1", "d1", "d3", "d4", "theta_offset6", "d6", "a6", "alpha6"}


def _data(model, key, n=N, noise=(0.0, 0.0), only=None, length=1.0, angle=0.1 * DEG):
    kq, ke, kn = jax.random.split(key, 3)
    q = jc.sim.joint_configurations(kq, model, n)
    true, err = jc.sim.robot_with_errors(ke, model, length, angle, only=only)
    T = jc.sim.tracker_poses(kn, true, q, B_TRUE, X_TRUE, *noise)
    return q, true, err, T


@pytest.fixture(scope="module")
def ur5e():
    return kinematics.robot("ur5e", unit="mm")


@pytest.fixture(scope="module")
def ur_noise_free(ur5e):
    q, _, _, T = _data(ur5e, jax.random.PRNGKey(0))
    report = kinematics.identifiability(ur5e, q, T)
    q, true, err, T = _data(ur5e, jax.random.PRNGKey(1), only=report.identified)
    return q, true, err, T, jc.calibrate_kinematics(ur5e, q, T, sigma=TRACKER), report


def test_ur5e_redundant_parameters_are_the_known_ones(ur5e, ur_noise_free):
    *_, r, report = ur_noise_free
    assert set(report.fixed) == UR_REDUNDANT
    assert set(r.fixed) == UR_REDUNDANT
    assert "base" in r.fixed["theta_offset1"] and "tool" in r.fixed["a6"] and "d2" in r.fixed["d3"]
    # 4 DH parameters per joint minus the redundant ones; with base and tool 28 = 4R + 6 - 2 (plain
    # DH cannot tilt the two parallel links, the 2 missing beta).
    assert len(report.identified) == 24 - len(UR_REDUNDANT)
    assert r.observability["condition"] > 1 and 0 < r.observability["O1"]


def test_ur5e_hayati_redundancies(ur5e):
    m = kinematics.robot("ur5e", unit="mm", hayati=True)
    q, _, _, T = _data(m, jax.random.PRNGKey(0))
    report = kinematics.identifiability(m, q, T)
    # With beta on the parallel links, d2 and d3 leave the model and nothing else is redundant.
    assert set(report.fixed) == UR_REDUNDANT - {"d3", "d4"}
    assert "beta2" in report.identified and "d4" in report.identified
    assert len(report.identified) + 12 == 30  # 4R + 6 independent parameters (Everett et al. 1987)


def test_noise_free_pose_recovery(ur_noise_free):
    q, true, err, T, r, report = ur_noise_free
    assert r.status == "ok"
    idx = [true.parameter_names.index(nm) for nm in report.identified]
    got = (
        np.asarray(r.model.links).ravel()[idx]
        - np.asarray(kinematics.robot("ur5e", "mm").links).ravel()[idx]
    )
    np.testing.assert_allclose(got, np.asarray(err)[idx], atol=1e-9)
    np.testing.assert_allclose(np.asarray(r.base), np.asarray(B_TRUE), atol=1e-9)
    np.testing.assert_allclose(np.asarray(r.tool), np.asarray(X_TRUE), atol=1e-9)
    assert float(r.rms_after[0]) < 1e-9 < 0.1 < float(r.rms_before[0])
    # predict() on new configurations equals the true robot.
    q2 = jc.sim.joint_configurations(jax.random.PRNGKey(7), true, 5)
    np.testing.assert_allclose(
        np.asarray(r.predict(q2)), np.asarray(B_TRUE @ true.forward(q2) @ X_TRUE), atol=1e-8
    )
    assert r.names[:6] == ("base.rx", "base.ry", "base.rz", "base.tx", "base.ty", "base.tz")
    assert "a2" in r.names and "theta_offset3" in r.names and "fixed" in r.summary()


def test_reported_base_and_tool_values_are_their_translations(ur_noise_free, tmp_path):
    # The summary's and the CLI JSON's value of "base.tx" was the translation part of
    # se3.log(T_tracker_base) (J_l^-1 t), which is not the base's x: for this base 1500 mm is
    # written, its translation's x is 616 mm. The names promise the translation (and the rotation
    # vector for rx, ry, rz).
    from jaxcal.cli._calibrate_kinematics import result_doc
    from jaxcal.kinematics._calibrate import _named_values

    *_, r, _ = ur_noise_free
    values = dict(zip(r.names, _named_values(r), strict=True))
    base, tool = np.asarray(r.base), np.asarray(r.tool)
    for T, head in ((base, "base"), (tool, "tool")):
        for i, axis in enumerate("xyz"):
            assert values[f"{head}.t{axis}"] == pytest.approx(T[i, 3], abs=1e-9)
        rotvec = [values[f"{head}.r{axis}"] for axis in "xyz"]
        np.testing.assert_allclose(
            np.asarray(se3.exp(np.r_[rotvec, 0, 0, 0]))[:3, :3], T[:3, :3], atol=1e-12
        )
    assert abs(base[0, 3] - np.asarray(se3.log(base))[3]) > 100.0  # the two readings differ here
    assert f"{base[0, 3]:.6g}" in r.summary()
    assert result_doc(None, r, "mm")["values"][3] == pytest.approx(base[0, 3])


def test_noise_free_point_recovery(ur5e):
    kq, ke = jax.random.split(jax.random.PRNGKey(3))
    q = jc.sim.joint_configurations(kq, ur5e, N)
    t = jnp.array([10.0, 20.0, 100.0])
    p0 = jc.sim.tracker_points(ke, ur5e, q, B_TRUE, t, 0.0)
    report = kinematics.identifiability(ur5e, q, p0, kind="point")
    # Position-only data: the tool point absorbs the whole last link (no tool orientation).
    assert UR_REDUNDANT <= set(report.fixed)
    true, err = jc.sim.robot_with_errors(ke, ur5e, 1.0, 0.1 * DEG, only=report.identified)
    p = jc.sim.tracker_points(ke, true, q, B_TRUE, t, 0.0)
    r = jc.calibrate_kinematics(ur5e, q, p, kind="point", fixed=report.fixed)
    idx = [true.parameter_names.index(nm) for nm in report.identified]
    got = np.asarray(r.model.links).ravel()[idx] - np.asarray(ur5e.links).ravel()[idx]
    np.testing.assert_allclose(got, np.asarray(err)[idx], atol=1e-9)
    np.testing.assert_allclose(np.asarray(r.tool)[:3, 3], np.asarray(t), atol=1e-9)
    np.testing.assert_allclose(np.asarray(r.predict(q)), np.asarray(p), atol=1e-8)


def _held_out(model, key, n_fit=N, ls_nominal=False):
    """Fit on n_fit noisy configurations, evaluate on 50 others with fresh tracker noise."""
    k1, k2 = jax.random.split(key)
    q, true, _, T = _data(model, k1, n_fit, TRACKER)
    r = jc.calibrate_kinematics(model, q, T, sigma=TRACKER)
    q2 = jc.sim.joint_configurations(jax.random.fold_in(k2, 1), model, 50)
    T2 = jc.sim.tracker_poses(k2, true, q2, B_TRUE, X_TRUE, *TRACKER)
    p_meas = np.asarray(T2)[:, :3, 3]

    def rms(P):
        return float(np.sqrt(np.mean(np.sum((np.asarray(P)[:, :3, 3] - p_meas) ** 2, -1))))

    if ls_nominal:  # nominal kinematics, base and tool by least squares
        nominal = jc.calibrate_kinematics(
            model, q, T, fixed=model.parameter_names, sigma=TRACKER
        ).predict(q2)
    else:  # nominal kinematics, base and tool from the closed-form start (saves a compilation)
        B0, X0 = _initial_frames("pose", model.forward(q), T, jnp.eye(4))
        nominal = B0 @ model.forward(q2) @ X0
    floor = rms(B_TRUE @ true.forward(q2) @ X_TRUE)
    return r, rms(nominal), rms(r.predict(q2)), floor


def test_noisy_held_out_accuracy_ur5e(ur5e, ur_noise_free):
    r, nominal, calibrated, floor = _held_out(ur5e, jax.random.PRNGKey(11))
    print(
        f"ur5e: held-out position rms nominal {nominal:.4f} mm, calibrated {calibrated:.4f} mm, "
        f"noise floor {floor:.4f} mm"
    )
    assert r.status == "ok" and set(r.fixed) == UR_REDUNDANT
    assert nominal > 20 * floor
    assert calibrated <= 1.2 * floor


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ur5e", "puma560"])
def test_noisy_held_out_accuracy_ls_nominal(name):
    m = kinematics.robot(name, unit="mm")
    r, nominal, calibrated, floor = _held_out(m, jax.random.PRNGKey(11), ls_nominal=True)
    print(
        f"{name}: held-out position rms nominal {nominal:.4f} mm, calibrated {calibrated:.4f} mm, "
        f"noise floor {floor:.4f} mm"
    )
    assert r.status == "ok"
    assert nominal > 20 * floor
    assert calibrated <= 1.2 * floor


@pytest.mark.slow
def test_implicit_gradient_matches_central_differences(ur5e, ur_noise_free):
    q, true, err, T, r, report = ur_noise_free
    T = jc.sim.tracker_poses(jax.random.PRNGKey(5), true, q, B_TRUE, X_TRUE, *TRACKER)
    k = r.names.index("a2") - 6
    e = jnp.array([0.3, -0.2, 0.1, 0.5, -0.4, 0.2])

    def f(t):
        Tt = T.at[3].set(T[3] @ se3.exp(t * e))
        return jc.calibrate_kinematics(ur5e, q, Tt, fixed=r.fixed, sigma=TRACKER).errors[k]

    g = jax.grad(f)(0.0)
    h = 1e-4
    fd = (f(h) - f(-h)) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-9)


def test_clear_errors(ur5e, ur_noise_free):
    q, _, _, T, r, _ = ur_noise_free
    with pytest.raises(ValueError, match="7 columns but the model ur5e has 6 joints"):
        jc.calibrate_kinematics(ur5e, jnp.zeros((N, 7)), T)
    puma = kinematics.robot("puma560", "mm")
    bad = np.zeros((N, 6))
    bad[4, 1] = -1.5  # joint 2 limit is -45 deg
    with pytest.raises(ValueError, match=r"q\[4, 1\].*outside joint 2's limits"):
        jc.calibrate_kinematics(puma, bad, T)
    # Only joint 6 moves: the data determine (next to) nothing.
    q1 = np.zeros((N, 6))
    q1[:, 5] = np.linspace(-1, 1, N)
    T1 = B_TRUE @ ur5e.forward(q1) @ X_TRUE
    with pytest.raises(ValueError, match="cannot determine|determine none"):
        jc.calibrate_kinematics(ur5e, q1, T1)
    with pytest.raises(ValueError, match="kind"):
        jc.calibrate_kinematics(ur5e, q, T, kind="ballbar")
    with pytest.raises(ValueError, match="not parameters"):
        jc.calibrate_kinematics(ur5e, q, T, fixed=["a9"])
    # (sigma 0 once read as 'cannot determine base.rx ...'; a negative one passed silently.)
    for sigma in ((0.0, 0.0), (-1e-5, -0.01), (np.nan, 0.1)):
        with pytest.raises(ValueError, match="sigma must be positive and finite"):
            jc.calibrate_kinematics(ur5e, q, T, sigma=sigma)


def test_cli_kinematics_takes_the_measurement_files_unit(tmp_path):
    import argparse

    from jaxcal.cli._calibrate_kinematics import load_measurements

    T = np.asarray(se3.random(jax.random.PRNGKey(2), (5,), translation_scale=0.5))
    jc.io.save_poses(tmp_path / "m.csv", T, unit="m")
    np.savetxt(tmp_path / "p.csv", T[:, :3, 3], delimiter=",")
    (tmp_path / "p.csv.meta.json").write_text('{"unit": "m"}')
    np.savetxt(tmp_path / "bare.csv", T[:, :3, 3], delimiter=",")

    def unit(kind, path, given=""):
        ns = argparse.Namespace(camera=None, kind=kind, measurements=str(path), unit=given)
        return load_measurements(ns)[2]

    assert unit("pose", tmp_path / "m.csv") == "m"  # was mm: the model scaled to mm, data in m
    assert unit("point", tmp_path / "p.csv") == "m"
    assert unit("point", tmp_path / "bare.csv") == "mm"  # nothing stated: the documented default
    assert unit("point", tmp_path / "bare.csv", "m") == "m"
    with pytest.raises(ValueError, match="caller asked for 'mm'"):
        unit("pose", tmp_path / "m.csv", "mm")


def test_cli_calibrate_kinematics(tmp_path, capsys, ur_noise_free):
    import json

    from jaxcal.cli._main import main

    q, true, err, T, r, report = ur_noise_free
    np.savetxt(
        tmp_path / "q.csv",
        np.rad2deg(np.asarray(q)),
        delimiter=",",
        header=",".join(f"q{i + 1}" for i in range(6)),
        comments="",
    )
    jc.io.save_poses(tmp_path / "tracker.csv", np.asarray(T), unit="mm")
    out = tmp_path / "r.json"
    argv = [
        "calibrate",
        "kinematics",
        "--model",
        "ur5e",
        "--joints",
        str(tmp_path / "q.csv"),
        "--degrees",
        "--measurements",
        str(tmp_path / "tracker.csv"),
        "--unit",
        "mm",
        "--noise",
        str(TRACKER[0] / DEG),
        str(TRACKER[1]),
        "--json",
        str(out),
        "--plot",
        str(tmp_path / "res.png"),
    ]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "theta_offset1" in text and "redundant with base.rz" in text and "1-sigma" in text
    assert (tmp_path / "res.png").stat().st_size > 1000
    doc = json.loads(out.read_text())
    assert doc["status"] == "ok" and set(doc["fixed"]) == UR_REDUNDANT
    np.testing.assert_allclose(np.asarray(doc["base"]), np.asarray(B_TRUE), atol=1e-6)
    np.testing.assert_allclose(np.asarray(doc["links"]), np.asarray(r.model.links), atol=1e-8)
    assert doc["residual_rms_translation"] < 1e-6 < 0.1 < doc["residual_rms_translation_before"]
    # A joint file one column short fails with one line naming the file.
    np.savetxt(tmp_path / "q5.csv", np.asarray(q)[:, :5], delimiter=",")
    argv[5] = str(tmp_path / "q5.csv")
    assert main(argv) == 1
    assert "q5.csv: 5 joint columns, but the model ur5e has 6 joints" in capsys.readouterr().err


def _recovery(model, key):
    q, _, _, T = _data(model, key)
    report = kinematics.identifiability(model, q, T)
    q, true, err, T = _data(model, jax.random.fold_in(key, 1), only=report.identified)
    r = jc.calibrate_kinematics(model, q, T, sigma=TRACKER)
    assert r.status == "ok" and set(r.fixed) == set(report.fixed)
    idx = [model.parameter_names.index(nm) for nm in report.identified]
    np.testing.assert_allclose(np.asarray(r.errors), np.asarray(err)[idx], atol=1e-9)
    np.testing.assert_allclose(np.asarray(r.base), np.asarray(B_TRUE), atol=1e-9)
    np.testing.assert_allclose(np.asarray(r.tool), np.asarray(X_TRUE), atol=1e-9)
    return report


def test_noise_free_recovery_poe():
    m = kinematics.robot("ur5e", unit="mm").to_poe()
    report = _recovery(m, jax.random.PRNGKey(21))
    # 4 per revolute joint + 6 (Everett et al. 1987): 24 + 6 = 30 with base and tool's 12, so 18
    # screw parameters; each joint's motion along its own screw (2 per joint) and the base's 6 are
    # absorbed.
    assert len(report.identified) == 18


@pytest.mark.slow
@pytest.mark.parametrize("name,hayati", [("ur5e", True), ("panda", False), ("iiwa7", False)])
def test_noise_free_recovery_other_models(name, hayati):
    _recovery(kinematics.robot(name, unit="mm", hayati=hayati), jax.random.PRNGKey(22))


@pytest.mark.slow
def test_estimated_noise_has_a_rotation_and_a_translation_level(ur5e, ur_noise_free):
    """Without ``sigma`` the rotation and translation noise levels are estimated separately
    (driver ``noise_groups``), so the reported 1-sigma matches the one computed with the simulated
    noise given. Before, one level for both, with rotations scaled by the spread of the measured
    positions: with tracker rotation noise 5x the share that scaling implies, the estimated-noise
    1-sigma were 0.74-4.1x those of the known noise; now 0.98-1.02. Each group's variance comes from
    3 * 60 - 14 residuals (relative sd of a std about 5.5 %): the band below is over 4 sd wide.
    Monte-Carlo (500 problems, UR5e, 0.002 deg / 0.02 mm, 28 unknowns): empirical/reported std per
    parameter 0.85-1.19 (N=30) and 0.89-1.10 (N=80) before, 0.95-1.10 and 0.93-1.07 after, as with
    ``sigma`` given (0.94-1.08, 0.93-1.07)."""
    report = ur_noise_free[-1]
    noise = (0.01 * DEG, 0.02)
    q, _, _, T = _data(ur5e, jax.random.PRNGKey(5), n=60, noise=noise, only=report.identified)
    known = jc.calibrate_kinematics(ur5e, q, T, sigma=noise, fixed=report.fixed)
    est = jc.calibrate_kinematics(ur5e, q, T, fixed=report.fixed)
    assert est.names == known.names
    ratio = np.asarray(est.std) / np.asarray(known.std)
    assert np.all((ratio > 0.78) & (ratio < 1.28)), dict(
        zip(est.names, np.round(ratio, 3), strict=True)
    )
