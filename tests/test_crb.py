"""The Cramér–Rao bound of hand-eye calibration (``jaxcal.study.hand_eye_crb``) and the noisy cells
it is computed for (``jaxcal.study.hand_eye_cells``), against independent truths:

- its residual Jacobians against jaxcal's hand-derived normal equations (unknowns) and central
  differences of the library's own pose residual on perturbed data (camera and robot noise);
- the sampled noise against its documented conventions (robot: right perturbation in the gripper
  frame; camera: translation noise in the camera frame, depth along the line of sight);
- with isotropic camera-only noise on exact data, the bound against ``hand_eye(noise=...)``'s
  covariance (which comes from its own closed-form Jacobian);
- the marginalised information against the Schur complement of the information with the robot
  poses as nuisance unknowns;
- a Monte-Carlo of the maximum-likelihood estimate in tiny noise (where it is efficient) against
  the bound, which must also tell apart the bound that leaves the robot noise out.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.handeye import _axxb_pose as pf, _motions as mo
from jaxcal.lie import se3

SETUPS = ("eye_in_hand", "eye_to_hand")
N_POSES = 12
SIGMA_ROT, SIGMA_T = np.radians(0.05), 0.3  # camera: rad, mm lateral (depth 3x)
ROBOT_ROT, ROBOT_T = 0.0005, 0.3  # rad, mm


@functools.cache
def _cells(setup: str, num: int = 2, seed: int = 3, scale: float = 1.0):
    """``num`` cells of ``N_POSES`` stations with the issue-14 noise times ``scale``."""
    return jc.study.hand_eye_cells(
        jax.random.PRNGKey(seed),
        num,
        setup=setup,
        n_poses=N_POSES,
        camera_cov=jc.study.camera_noise_covariance(scale * SIGMA_ROT, scale * SIGMA_T, 3.0),
        robot_cov=jc.study.robot_noise_covariance(scale * ROBOT_ROT, scale * ROBOT_T),
    )


@jax.jit
def _res_of(X, Y, Tbg, C, eye_to_hand):
    """The library's pose residuals ``(N, 6)`` at measured robot and camera poses."""
    return mo.pose_residuals(X, Y, mo.robot_poses(Tbg, eye_to_hand), C)


@jax.jit
def _central_differences(X, Y, Tbg, C, eye_to_hand):
    """``(N, 6, 6)`` each: central differences of :func:`_res_of` in the robot right tangent
    ``Tbg exp(e)`` and in the camera perturbation ``(R Exp(e_r), t + e_t)``."""
    h = 1e-6

    def robot(e):
        return _res_of(X, Y, Tbg @ se3.exp(e), C, eye_to_hand)

    def camera(e):
        R = C[:, :3, :3] @ jc.lie.so3.exp_matrix(e[:, :3])
        return _res_of(X, Y, Tbg, se3.from_rt(R, C[:, :3, 3] + e[:, 3:]), eye_to_hand)

    def column(f, k):
        E = jnp.broadcast_to(h * jnp.eye(6)[k], (C.shape[0], 6))
        return (f(E) - f(-E)) / (2 * h)

    dG = jnp.stack([column(robot, k) for k in range(6)], -1)
    dC = jnp.stack([column(camera, k) for k in range(6)], -1)
    return dG, dC


@pytest.mark.parametrize("setup", SETUPS)
def test_residual_jacobians_match_library_and_finite_differences(setup):
    c = _cells(setup)
    e2h = jnp.asarray(setup == "eye_to_hand")
    X, Y = c.X[0], c.Y[0]
    # At noisy data, so the residuals (and the inverse left Jacobian) are not trivial.
    Tbg, C = c.T_base_gripper[0], c.T_cam_target[0]
    J, JC, JG = jc.study.residual_jacobians(X, Y, Tbg, C, e2h)
    G = mo.robot_poses(Tbg, e2h)
    # Unknowns: jaxcal's closed-form normal equations H = sum J^T J (unit weights).
    r, H, _ = jax.jit(pf.normal_equations)(X, Y, pf.pack(G, C), jnp.ones((N_POSES, 6)))
    H_mine = np.einsum("nri,nrj->ij", J, J)
    np.testing.assert_allclose(H_mine, H, rtol=1e-7, atol=1e-9 * np.abs(H).max())
    assert np.abs(r).max() > 1e-4  # really at noisy data
    # Noise: central differences of the library's residual on perturbed measurements.
    dG, dC = _central_differences(X, Y, Tbg, C, e2h)
    np.testing.assert_allclose(JG, dG, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(JC, dC, rtol=1e-5, atol=1e-6)


def _close_cov(S_hat, S, rel):
    """Entries of ``S_hat`` within ``rel * sqrt(S_ii S_jj)`` of ``S``."""
    d = np.sqrt(np.diag(S))
    excess = np.abs(S_hat - S) / np.outer(d, d)
    assert excess.max() <= rel, (excess.max(), S_hat, S)


def test_noise_follows_documented_frames():
    n = 4000
    key = jax.random.PRNGKey(5)
    T = se3.from_rt(jc.lie.so3.exp_matrix(jnp.array([0.7, -1.9, 0.4])), jnp.array([300.0, 0, 0]))
    cov = np.diag([1e-4, 4e-4, 9e-4, 0.01, 0.04, 0.25])
    # Robot: T exp(xi), xi in the gripper frame: log(inv(T) T') has covariance cov.
    Tr = jc.study.perturb_robot_poses(key, jnp.broadcast_to(T, (n, 4, 4)), cov)
    xi = np.asarray(se3.local(T, Tr))
    _close_cov(np.cov(xi.T), cov, 0.1)  # sampling sd 0.016-0.022
    # ...and not in the base frame: there the translation spread is rotated.
    d_base = np.asarray(Tr[:, :3, 3] - T[:3, 3])
    assert np.abs(np.cov(d_base.T) - cov[3:, 3:]).max() > 0.05
    # Camera: (R Exp(e_r), t + e_t), t in the camera frame.
    Tc = jc.study.perturb_camera_poses(key, jnp.broadcast_to(T, (n, 4, 4)), cov)
    e_r = np.asarray(jc.lie.so3.log_matrix(T[:3, :3].T @ Tc[:, :3, :3]))
    e_t = np.asarray(Tc[:, :3, 3] - T[:3, 3])
    _close_cov(np.cov(np.c_[e_r, e_t].T), cov, 0.1)
    # Depth is along the optical axis z: the target lies straight ahead in every station, and
    # the simulated camera noise is 3x larger along z than across.
    c = _cells("eye_in_hand")
    t = np.asarray(c.T_cam_target_true[..., :3, 3])
    assert (t[..., 2] / np.linalg.norm(t, axis=-1)).min() > 0.99
    assert 300.0 <= float(c.distance.min()) and float(c.distance.max()) <= 800.0
    sd = np.sqrt(np.diag(np.asarray(c.camera_cov)))
    np.testing.assert_allclose(sd[3:], [SIGMA_T, SIGMA_T, 3 * SIGMA_T])


@pytest.mark.parametrize("setup", SETUPS)
def test_bound_equals_hand_eye_covariance_for_isotropic_known_noise(setup):
    c = _cells(setup, num=1)
    sr, st = 2e-3, 0.5
    cam = np.diag([sr**2] * 3 + [st**2] * 3)
    Tbg, C = c.T_base_gripper_true[0], c.T_cam_target_true[0]
    b = jc.study.hand_eye_crb(c.X[0], c.Y[0], Tbg, C, cam, None, setup)
    b0 = jc.study.hand_eye_crb(c.X[0], c.Y[0], Tbg, C, cam, np.zeros((6, 6)), setup)
    r = jc.hand_eye(np.asarray(Tbg), np.asarray(C), setup=setup, noise=(sr, st))
    assert r.status == "ok"
    np.testing.assert_allclose(np.asarray(r.X), np.asarray(c.X[0]), atol=1e-8)
    np.testing.assert_allclose(b.covariance, r.covariance, rtol=1e-6, atol=0)
    np.testing.assert_allclose(b0.covariance, b.covariance, rtol=1e-12)
    # Robot noise only adds information loss: the bound grows in every direction.
    br = jc.study.hand_eye_crb(c.X[0], c.Y[0], Tbg, C, cam, c.robot_cov, setup)
    assert np.linalg.eigvalsh(np.asarray(br.covariance - b.covariance)).min() > 0


@pytest.mark.parametrize("setup", SETUPS)
def test_marginal_information_is_schur_complement_with_nuisance_robot_poses(setup):
    c = _cells(setup, num=1)
    X, Y, Tbg, C = c.X[0], c.Y[0], c.T_base_gripper_true[0], c.T_cam_target_true[0]
    b = jc.study.hand_eye_crb(X, Y, Tbg, C, c.camera_cov, c.robot_cov, setup)
    J, JC, JG = (np.asarray(a) for a in jc.study.residual_jacobians(X, Y, Tbg, C, setup))
    # Camera measurements predicted from (X, Y, true robot poses xi_i); robot measured directly.
    Wc = np.linalg.inv(JC @ np.asarray(c.camera_cov) @ np.swapaxes(JC, -1, -2))
    n = N_POSES
    F = np.zeros((12 + 6 * n, 12 + 6 * n))
    for i in range(n):
        A = np.zeros((6, 12 + 6 * n))
        A[:, :12], A[:, 12 + 6 * i : 18 + 6 * i] = J[i], JG[i]
        F += A.T @ Wc[i] @ A
        s = slice(12 + 6 * i, 18 + 6 * i)
        F[s, s] += np.linalg.inv(np.asarray(c.robot_cov))
    schur = F[:12, :12] - F[:12, 12:] @ np.linalg.solve(F[12:, 12:], F[12:, :12])
    np.testing.assert_allclose(b.information, schur, rtol=1e-7, atol=1e-9 * np.abs(schur).max())
    # And the X block of the inverse of the full information is the bound.
    full = np.linalg.inv(F)[:6, :6]
    np.testing.assert_allclose(b.covariance, full, rtol=1e-5)


@jax.jit
def _fit_batch(X, Y, Tbg, C, S, eye_to_hand):
    """Generalised least squares from the truth for a batch of noisy data sets of one cell."""

    def fit(G, Cm):
        return jc.study.crb_weighted_fit(X, Y, G, Cm, S, eye_to_hand, 3)[0]

    return jax.vmap(fit)(Tbg, C)


# Slow (1500 draws per setup, a program of their own): the fast tier checks the bound exactly
# against hand_eye's covariance (test_bound_equals_hand_eye_covariance_...).
@pytest.mark.slow
@pytest.mark.parametrize("setup", SETUPS)
def test_bound_matches_monte_carlo_of_maximum_likelihood(setup):
    """One pose set, 1500 noise draws at a tenth of issue 14's noise (anisotropic camera + robot),
    each solved by generalised least squares weighted with the true residual covariances (the
    maximum-likelihood estimate; efficient to first order, so at this noise its covariance is the
    bound): the whitened empirical covariance must be the identity within sampling error."""
    trials = 1500
    c = _cells(setup, num=1, scale=0.1)
    X, Y, Tbg, C = c.X[0], c.Y[0], c.T_base_gripper_true[0], c.T_cam_target_true[0]
    b = jc.study.hand_eye_crb(X, Y, Tbg, C, c.camera_cov, c.robot_cov, setup)
    k_c, k_r = jax.random.split(jax.random.PRNGKey(17))
    Cn = jc.study.perturb_camera_poses(
        k_c, jnp.broadcast_to(C, (trials, N_POSES, 4, 4)), c.camera_cov
    )
    Gn = jc.study.perturb_robot_poses(
        k_r, jnp.broadcast_to(Tbg, (trials, N_POSES, 4, 4)), c.robot_cov
    )

    Xh = _fit_batch(X, Y, Gn, Cn, b.residual_covariance, jnp.asarray(setup == "eye_to_hand"))
    e = np.asarray(jc.study.tangent_errors(Xh, X))
    L = np.linalg.cholesky(np.asarray(b.covariance))
    z = np.linalg.solve(L, e.T).T
    S = z.T @ z / trials  # whitened second moment (the estimate is unbiased to first order)
    # Sampling sd: diagonal sqrt(2/T) = 0.037, off-diagonal sqrt(1/T) = 0.026.
    np.testing.assert_allclose(S, np.eye(6), atol=0.15)
    nees = np.mean(np.sum(z**2, -1))
    assert abs(nees - 6.0) < 0.5, nees  # sd 0.09
    # The test can fail: the camera-only bound is far from these errors.
    b_cam = jc.study.hand_eye_crb(X, Y, Tbg, C, c.camera_cov, None, setup)
    z_cam = np.linalg.solve(np.linalg.cholesky(np.asarray(b_cam.covariance)), e.T).T
    assert np.mean(np.sum(z_cam**2, -1)) > 8.0
