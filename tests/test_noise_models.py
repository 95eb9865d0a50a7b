"""Noise models of the driver and of hand_eye: full/whitened weights against closed-form
generalised least squares, the per-axis and robot-noise models against the isotropic one on data
with that noise (simulated ground truth), and the boundary's errors."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.lie import se3, so3


def _linear_problem(seed, n=150):
    """``y_k = A_k x + e_k`` in blocks of 2 with correlated, unequal noise."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, 2, 3))
    x = np.array([1.0, -2.0, 0.5])
    S = np.array([[4.0, 1.5], [1.5, 1.0]]) * 1e-4
    y = np.einsum("ndp,p->nd", A, x) + rng.multivariate_normal(np.zeros(2), S, size=n)
    return A, y, S


def _residual(x, a):
    return a[1] - jnp.einsum("ndp,p->nd", a[0], x)


def _gls(A, y, S):
    L = np.linalg.inv(np.linalg.cholesky(S))
    Aw = np.einsum("ij,njp->nip", L, A).reshape(-1, A.shape[-1])
    yw = np.einsum("ij,nj->ni", L, y).ravel()
    x = np.linalg.lstsq(Aw, yw, rcond=None)[0]
    return x, np.linalg.inv(Aw.T @ Aw)


def test_whitening_weights_are_generalised_least_squares():
    A, y, S = _linear_problem(0)
    x_ref, cov_ref = _gls(A, y, S)
    W = np.broadcast_to(np.linalg.inv(np.linalg.cholesky(S)), (len(A), 2, 2))
    sol = jc.least_squares(_residual, jnp.zeros(3), (A, y), weights=W, noise="known")
    np.testing.assert_allclose(sol.x, x_ref, atol=1e-10)
    np.testing.assert_allclose(sol.covariance, cov_ref, rtol=1e-8)


def test_full_noise_estimate_is_gls_with_the_residual_covariance():
    """``noise_groups="full"``: ordinary least squares first, the 2x2 covariance of its residuals
    (``n - p/d`` rows' worth), then GLS whitened by it; the covariance scaled by ``s^2``."""
    A, y, _ = _linear_problem(1)
    n, d, p = A.shape
    x_ols = np.linalg.lstsq(A.reshape(-1, p), y.ravel(), rcond=None)[0]
    r = y - np.einsum("ndp,p->nd", A, x_ols)
    S_hat = r.T @ r / (n - p / d)
    x_ref, cov_ref = _gls(A, y, S_hat)
    sol = jc.least_squares(_residual, jnp.zeros(3), (A, y), noise_groups="full")
    np.testing.assert_allclose(sol.x, x_ref, atol=1e-9)
    s2 = float(sol.noise_variance)
    np.testing.assert_allclose(sol.covariance, s2 * cov_ref, rtol=1e-6)


def test_noise_adapt_splits_only_groups_the_data_reject():
    """Columns 0, 1 grouped: their variances differ 4x (Bartlett rejects), so ``noise_adapt``
    gives the per-column answer; with equal variances it keeps the grouped one."""
    A, y, S = _linear_problem(2)
    y_eq = np.einsum("ndp,p->nd", A, [1.0, -2.0, 0.5]) + 0.01 * np.random.default_rng(3).normal(
        size=y.shape
    )

    def solve(data, groups, adapt=None):
        return jc.least_squares(
            _residual, jnp.zeros(3), data, noise_groups=groups, noise_adapt=adapt
        ).x

    np.testing.assert_allclose(solve((A, y), (0, 0), "columns"), solve((A, y), (0, 1)), atol=1e-12)
    np.testing.assert_allclose(
        solve((A, y_eq), (0, 0), "columns"), solve((A, y_eq), (0, 0)), atol=1e-12
    )
    # Correlated columns: "full" switches to the full covariance.
    np.testing.assert_allclose(solve((A, y), (0, 0), "full"), solve((A, y), "full"), atol=1e-12)


def test_hand_eye_known_noise_forms_agree(hand_eye_problem_mm):
    """The same known noise as (sigma_rot, sigma_trans), 6 sigmas, a (6, 6) and an (N, 6, 6)
    covariance: one answer (per-component weights vs whitening matrices)."""
    p = hand_eye_problem_mm(11, 12)
    sig = np.array([np.radians(0.1)] * 3 + [0.5] * 3)
    r2 = jc.hand_eye(p.T_base_gripper, p.T_cam_target, noise=(sig[0], sig[3]))
    r6 = jc.hand_eye(p.T_base_gripper, p.T_cam_target, noise=sig)
    rc = jc.hand_eye(p.T_base_gripper, p.T_cam_target, noise=np.diag(sig**2))
    rn = jc.hand_eye(p.T_base_gripper, p.T_cam_target, noise=np.tile(np.diag(sig**2), (12, 1, 1)))
    for r in (r6, rc, rn):
        np.testing.assert_allclose(r.X, r2.X, atol=1e-9)
        np.testing.assert_allclose(r.covariance, r2.covariance, rtol=1e-7, atol=1e-14)


@pytest.fixture(scope="module")
def cells():
    """64 eye-in-hand cells x 12 poses (exact poses and truth)."""
    p = jc.sim.hand_eye_problem(jax.random.PRNGKey(21), 12, shape=(64,), scale=1000.0)
    return p.T_base_gripper_true, p.T_cam_target_true, np.asarray(p.X)


def _noisy(key, G, C, camera_t, robot):
    """Camera noise ``0.05 deg`` and ``camera_t`` (x, y, z: camera frame) mm; robot pose noise
    ``robot = (rad, mm)``."""
    k = jax.random.split(key, 4)
    e_r = np.radians(0.05) * jax.random.normal(k[0], C.shape[:-2] + (3,))
    e_t = jax.random.normal(k[1], C.shape[:-2] + (3,)) * jnp.asarray(camera_t)
    C = se3.from_rt(C[..., :3, :3] @ so3.exp_matrix(e_r), C[..., :3, 3] + e_t)
    g_r = robot[0] * jax.random.normal(k[2], G.shape[:-2] + (3,))
    g_t = robot[1] * jax.random.normal(k[3], G.shape[:-2] + (3,))
    G = se3.from_rt(G[..., :3, :3] @ so3.exp_matrix(g_r), G[..., :3, 3] + g_t)
    return np.asarray(G), np.asarray(C)


def _mse(r, X):
    return float(np.mean(np.sum((np.asarray(r.X)[..., :3, 3] - X[..., :3, 3]) ** 2, -1)))


def test_auto_noise_model_finds_depth_noise_in_one_problem(hand_eye_problem_mm):
    """Fast sibling of the two statistical comparisons below: on one 24-pose problem whose camera
    translation noise is 5x larger along the optical axis, the default (auto) model's answer is
    the one weighted by the true per-axis sigmas (to a fraction of its 1-sigma), not the
    isotropic one."""
    p = hand_eye_problem_mm(31, 24)
    sig = np.array([np.radians(0.05)] * 3 + [0.2, 0.2, 1.0])
    G, C = _noisy(
        jax.random.PRNGKey(32), p.T_base_gripper_true, p.T_cam_target_true, sig[3:], (0, 0)
    )
    auto, known = jc.hand_eye(G, C), jc.hand_eye(G, C, noise=sig)
    iso = jc.hand_eye(G, C, noise=(sig[0], float(np.sqrt(np.mean(sig[3:] ** 2)))))
    std = np.asarray(known.std)
    d_auto = np.abs(np.asarray(se3.local(known.X, auto.X))) / std
    d_iso = np.abs(np.asarray(se3.local(known.X, iso.X))) / std
    assert d_auto.max() < 0.3 * d_iso.max(), (d_auto, d_iso)
    e = np.abs(np.asarray(se3.local(p.X, auto.X))) / np.asarray(auto.std)
    assert e.max() < 4, e


@pytest.mark.slow
def test_per_axis_noise_model_beats_isotropic_on_a_depth_noisy_camera(cells):
    """Translation noise 5x larger along the optical axis, exact robot."""
    G, C = _noisy(jax.random.PRNGKey(22), cells[0], cells[1], [0.2, 0.2, 1.0], (0.0, 0.0))
    iso = _mse(jc.hand_eye(G, C, noise_model="isotropic"), cells[2])
    per_axis = _mse(jc.hand_eye(G, C, noise_model="per_axis"), cells[2])
    auto = _mse(jc.hand_eye(G, C), cells[2])
    assert per_axis < 0.9 * iso, (iso, per_axis)
    assert auto < 0.9 * iso, (iso, auto)


@pytest.mark.slow
def test_robot_noise_model_beats_ignoring_it(cells):
    """Robot rotation noise 0.002 rad (through the lever arm the largest error), isotropic
    camera."""
    G, C = _noisy(jax.random.PRNGKey(23), cells[0], cells[1], [0.1, 0.1, 0.1], (0.002, 0.1))
    iso = _mse(jc.hand_eye(G, C, noise_model="isotropic"), cells[2])
    robot = _mse(jc.hand_eye(G, C, robot_noise=(0.002, 0.1)), cells[2])
    assert robot < 0.9 * iso, (iso, robot)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(noise=(0.1, 0.2, 0.3)), "noise must be"),
        (dict(noise=[1e-3] * 5 + [-1.0]), "positive"),
        (dict(noise=-np.eye(6)), "positive definite"),
        (dict(noise=np.triu(np.ones((6, 6)))), "symmetric"),
        (dict(noise_model="diagonal"), "noise_model must be"),
        (dict(robot_noise=(0.001, -0.1)), "robot_noise"),
    ],
)
def test_bad_noise_options_raise(hand_eye_problem_mm, kwargs, match):
    p = hand_eye_problem_mm(11, 12)
    with pytest.raises(ValueError, match=match):
        jc.hand_eye(p.T_base_gripper, p.T_cam_target, **kwargs)


# Slow (statistical, 1500 poses): the fast tier checks the driver's variance components on a small
# problem (tests/test_solve.py).
@pytest.mark.slow
def test_robot_noise_estimate_recovers_the_simulated_variances():
    """The robot's rotation noise, estimated jointly with the camera's per-axis variances by the
    driver's variance components (Fisher scoring on the residuals' covariances ``diag(c) + s_r^2
    J_i^R J_i^R^T``, as ``noise_model="robot"`` sets them up), on residuals drawn from the true
    model (camera 0.05 deg, 0.3/0.3/0.9 mm; robot 0.0005 rad, 0.3 mm) at an eye-to-hand cell's
    poses; 1500 poses, so the estimate is within a few percent."""
    from jaxcal.handeye import _axxb_pose as pose_form, _motions as mo
    from jaxcal.solve import _variance_components as vc

    n = 1500
    cells = jc.study.hand_eye_cells(
        jax.random.PRNGKey(5),
        1,
        setup="eye_to_hand",
        n_poses=n,
        camera_cov=np.eye(6),
        robot_cov=np.eye(6),
    )
    G = mo.robot_poses(jnp.asarray(cells.T_base_gripper_true[0]), True)
    C = jnp.asarray(cells.T_cam_target_true[0])
    J = pose_form.robot_jacobians(jnp.asarray(cells.X[0]), jnp.asarray(cells.Y[0]), G, C, True)
    c_true = np.array([np.radians(0.05) ** 2] * 3 + [0.09, 0.09, 0.81])
    s_true = np.array([5e-4, 0.3])
    S = np.diag(c_true) + np.asarray(pose_form.robot_covariances(None, None, G, C, s_true, True, J))
    z = np.random.default_rng(6).normal(size=(n, 6))
    r = np.einsum("nij,nj->ni", np.linalg.cholesky(S), z)
    A = jnp.einsum("nia,nja->nij", J[..., :3], J[..., :3])[:, None]
    c, t = jax.jit(vc.estimate, static_argnums=2)(jnp.asarray(r), jnp.ones(n), tuple(range(6)), A)
    assert abs(np.sqrt(float(t[0])) / s_true[0] - 1) < 0.1, t
    # The robot's isotropic translation noise is the same in the camera frame at every pose:
    # it is counted in the camera's translation variances.
    np.testing.assert_allclose(np.asarray(c)[3:], c_true[3:] + s_true[1] ** 2, rtol=0.12)
    np.testing.assert_allclose(np.asarray(c)[:3], c_true[:3], rtol=0.15)


def test_auto_noise_model_rule():
    from jaxcal.handeye._axxb import AUTO_ROBOT, resolve_noise_model

    assert resolve_noise_model("auto", AUTO_ROBOT, robot_side=True) == "robot"
    assert resolve_noise_model("auto", AUTO_ROBOT - 1, robot_side=True) == "auto"
    assert resolve_noise_model("auto", 25, robot_side=False) == "auto"
    assert resolve_noise_model("auto", 60, robot_side=None) == "auto_full"
    A = jc.lie.se3.exp(jnp.asarray(np.random.default_rng(0).normal(size=(6, 6))))
    with pytest.raises(ValueError, match="needs the robot poses"):
        jc.solve_axxb(A, A, noise_model="robot")


def test_full_noise_model_needs_enough_poses():
    """noise_model="full" estimates a 6x6 covariance (21 parameters) from the residual 6-vectors:
    from 3 poses (noise 1e-3 rad, 0.5 mm) it was singular and hand_eye answered "ok" with a
    translation 1-sigma of 1e-6 mm (isotropic: 0.6 mm; the actual error ~0.5 mm), solve_axxb
    (2 motions) 3e-7, robot_world_hand_eye 1e-4; 6 poses gave inf once in 5. Fewer than
    MIN_FULL = 8 poses (motions) are refused; from 8 on the 1-sigma is the isotropic one's size."""
    from jaxcal.handeye._axxb import MIN_FULL

    def data(n, seed):
        prob = jc.sim.hand_eye_problem(
            jax.random.PRNGKey(seed), n_poses=n, rotation_noise=1e-3, translation_noise=0.5
        )
        return prob.T_base_gripper, prob.T_cam_target

    G, C = data(3, 0)
    A, B = se3.inverse(G[:-1]) @ G[1:], C[:-1] @ se3.inverse(C[1:])
    for call in (
        lambda: jc.hand_eye(G, C, noise_model="full"),
        lambda: jc.robot_world_hand_eye(G, C, noise_model="full"),
        lambda: jc.solve_axxb(A, B, noise_model="full"),
    ):
        with pytest.raises(ValueError, match=f"noise_model='full'.*at least {MIN_FULL}"):
            call()
    # known noise: nothing estimated, no count needed
    assert jc.hand_eye(G, C, noise=(1e-3, 0.5)).status == "ok"
    assert jc.robot_world_hand_eye(G, C, noise=(1e-3, 0.5), noise_model="full").status == "ok"
    G, C = data(MIN_FULL, 1)
    full = np.asarray(jc.hand_eye(G, C, noise_model="full", robust=None).std)
    iso = np.asarray(jc.hand_eye(G, C, noise_model="isotropic", robust=None).std)
    assert np.all((full > iso / 4) & (full < iso * 4)), (full, iso)
