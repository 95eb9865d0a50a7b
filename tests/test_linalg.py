"""Plain-jnp small linear algebra (jaxcal._linalg, DenseQR) against numpy, and the guarantee it
exists for: batched solver programs contain no LAPACK call (jaxlib 0.10's batched CPU LAPACK kernels
deadlock when two run at once on a two-thread pool)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest

import jaxcal as jc
from jaxcal import _linalg as la
from jaxcal.solve._linear_solver import DenseQR


@pytest.mark.parametrize("n", [3, 4, 6, 12, 18])
def test_eigh_matches_numpy(n):
    rng = np.random.default_rng(n)
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    lam = np.sort(rng.normal(size=n))
    lam[1] = lam[0]  # a repeated eigenvalue: any basis of its eigenspace is right
    S = (Q * lam) @ Q.T
    w, V = jax.jit(la.eigh)(jnp.asarray(S))
    np.testing.assert_allclose(np.asarray(w), lam, atol=1e-13)
    np.testing.assert_allclose(np.asarray(V.T @ V), np.eye(n), atol=1e-13)
    np.testing.assert_allclose(np.asarray((V * w) @ V.T), S, atol=1e-13)


def _solve(A, b):
    return lx.linear_solve(lx.MatrixLinearOperator(A), b, DenseQR()).value


def test_dense_qr_matches_lstsq_tall_wide_transposed_and_ill_conditioned():
    rng = np.random.default_rng(0)
    solve = jax.jit(_solve)
    for shape in ((30, 6), (6, 6), (4, 9)):
        A, b = rng.normal(size=shape), rng.normal(size=shape[0])
        np.testing.assert_allclose(
            np.asarray(solve(A, b)), np.linalg.lstsq(A, b, rcond=None)[0], atol=1e-13
        )
    U, _ = np.linalg.qr(rng.normal(size=(30, 6)))
    W, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    A = U @ np.diag(np.logspace(0, -7, 6)) @ W.T  # condition 1e7: normal equations lose it all
    b = rng.normal(size=30)
    ref = np.linalg.lstsq(A, b, rcond=None)[0]
    assert np.abs(np.asarray(solve(A, b)) - ref).max() < 1e-8 * np.abs(ref).max()
    # transpose solve (the implicit-function adjoint): minimum-norm solution of A^T y = c
    A, c = rng.normal(size=(9, 4)), rng.normal(size=4)
    state, _ = DenseQR().transpose(DenseQR().init(lx.MatrixLinearOperator(jnp.asarray(A)), {}), {})
    y = DenseQR().compute(state, jnp.asarray(c), {})[0]
    np.testing.assert_allclose(np.asarray(y), np.linalg.lstsq(A.T, c, rcond=None)[0], atol=1e-13)
    # rank deficient: finite, and as good a fit as the pseudo-inverse
    A = rng.normal(size=(9, 4))
    A[:, 3] = A[:, 2]
    b = rng.normal(size=9)
    x = np.asarray(solve(A, b))
    assert np.all(np.isfinite(x))
    best = np.linalg.norm(A @ np.linalg.lstsq(A, b, rcond=None)[0] - b)
    assert np.linalg.norm(A @ x - b) <= best * (1 + 1e-10)


def test_pinv_solve_derivatives_match_central_differences_full_and_deficient_rank():
    # N^+ b differentiated in N and b (constant rank): reverse mode through the Jacobi sweeps gave
    # NaN for this ordinary positive-definite N (and so for every closed form solving with it).
    rng = np.random.default_rng(5)
    b = jnp.asarray(rng.normal(size=3))
    full = jnp.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]])
    U = jnp.asarray(np.linalg.qr(rng.normal(size=(3, 3)))[0])
    deficient = U[:, :2] @ jnp.diag(jnp.array([5.0, 2.0])) @ U[:, :2].T  # rank 2
    for N, dN in ((full, rng.normal(size=(3, 3))), (deficient, None)):
        if dN is None:  # a perturbation that keeps the rank: N -> (U + t dU) S (U + t dU)^T
            dU = jnp.asarray(rng.normal(size=(3, 2)))
            dN = dU @ jnp.diag(jnp.array([5.0, 2.0])) @ U[:, :2].T
        dN = jnp.asarray(dN + dN.T)
        db = jnp.asarray(rng.normal(size=3))
        f = lambda t, N=N, dN=dN, db=db: la.pinv_solve(N + t * dN, b + t * db)  # noqa: E731
        _, ad = jax.jvp(f, (0.0,), (1.0,))
        h = 1e-6
        fd = (f(h) - f(-h)) / (2 * h)
        np.testing.assert_allclose(np.asarray(ad), np.asarray(fd), rtol=1e-6, atol=1e-8)
        # Reverse mode: the gradient in N, contracted with dN, is the slope along dN (b fixed).
        F = lambda M, db=db: jnp.sum(la.pinv_solve(M, b) * db)  # noqa: E731
        g = jax.grad(F)(N)
        assert np.all(np.isfinite(np.asarray(g)))
        slope = (F(N + h * dN) - F(N - h * dN)) / (2 * h)
        np.testing.assert_allclose(float(jnp.sum(g * dN)), float(slope), rtol=1e-6, atol=1e-8)


def test_nearest_rotation_matches_svd_projection():
    rng = np.random.default_rng(1)
    M = rng.normal(size=(20, 3, 3))
    R = np.asarray(jc.lie.so3.project(M))
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    ref = (U * np.stack([np.ones(20), np.ones(20), d], -1)[:, None, :]) @ Vt
    np.testing.assert_allclose(R, ref, atol=1e-12)


def _hand_eye_problem(n_poses, batch, seed=0):
    prob = jc.sim.hand_eye_problem(
        jax.random.PRNGKey(seed),
        n_poses=n_poses,
        rotation_noise=1e-3,
        translation_noise=1e-3,
        shape=(batch,),
    )
    return prob.T_base_gripper, prob.T_cam_target


def test_batched_solver_programs_contain_no_lapack_call():
    """The deadlock needs batched LAPACK custom calls; the LM solver core and the AX=XB / AX=YB
    solvers must not emit any (their HLO is inspected, nothing is run)."""
    programs = {
        "hand_eye lm": lambda G, C: jc.hand_eye(G, C, method="lm"),
        # the driver's variance components (noise_model="robot", eye-to-hand's default): per-pose
        # 6x6 covariances and their whitening matrices
        "hand_eye robot": lambda G, C: jc.hand_eye(G, C, noise_model="robot"),
        "solve_axyb lm": lambda G, C: jc.solve_axyb(C, jc.lie.se3.inverse(G), method="lm"),
    }
    data = _hand_eye_problem(8, 4)
    for name, fn in programs.items():
        found = _lapack_calls(fn, data)
        assert not found, (name, found)


# Slow (~15 s of tracing): the other whitened noise models share la.whitening_matrix with "robot".
@pytest.mark.slow
def test_other_whitened_noise_models_contain_no_lapack_call():
    programs = {
        "hand_eye full": lambda G, C: jc.hand_eye(G, C, noise_model="full"),
        # robot_noise given: one 6x6 covariance per pose, as a known noise=(N, 6, 6) gives
        "hand_eye robot_noise": lambda G, C: jc.hand_eye(G, C, robot_noise=(1e-3, 0.1)),
    }
    data = _hand_eye_problem(8, 4)
    for name, fn in programs.items():
        found = _lapack_calls(fn, data)
        assert not found, (name, found)
    # "auto" tests for correlated components from 50 poses on (a likelihood-ratio test, whitening)
    assert not _lapack_calls(jc.hand_eye, _hand_eye_problem(50, 2, seed=1))


def test_study_noise_harness_is_free_of_lapack():
    """The issue-14 harness runs vmapped over hundreds of cells: simulation, bound, oracle fit."""
    cam = jc.study.camera_noise_covariance(1e-3, 0.3, 3.0)
    robot = jc.study.robot_noise_covariance(5e-4, 0.3)

    def harness(key):
        cells = jc.study.hand_eye_cells(key, 3, n_poses=6, camera_cov=cam, robot_cov=robot)
        crb = jc.study.cells_crb(cells)
        fit = jax.vmap(jc.study.crb_weighted_fit, in_axes=(0, 0, 0, 0, 0))
        return crb.covariance, fit(
            cells.X, cells.Y, cells.T_base_gripper, cells.T_cam_target, crb.residual_covariance
        )

    assert not _lapack_calls(harness, (jax.random.PRNGKey(0),))


def test_batched_cholesky_inverse_and_logdet_match_numpy():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 2, 6, 6))
    S = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(6)
    np.testing.assert_allclose(np.asarray(la.cholesky(S)), np.linalg.cholesky(S), atol=1e-13)
    inv = np.linalg.inv(S)
    np.testing.assert_allclose(np.asarray(la.spd_inverse(S)), inv, atol=1e-12 * np.abs(inv).max())
    np.testing.assert_allclose(np.asarray(la.logdet_spd(S)), np.linalg.slogdet(S)[1], atol=1e-12)
    W = np.asarray(la.whitening_matrix(S))
    np.testing.assert_allclose(np.triu(W, 1), 0.0)  # lower triangular
    np.testing.assert_allclose(np.swapaxes(W, -1, -2) @ W, inv, atol=1e-12 * np.abs(inv).max())
    M = rng.normal(size=(5, 3, 3))
    np.testing.assert_allclose(np.asarray(la.det3(M)), np.linalg.det(M), atol=1e-13)


# -- every public vmapped program of the geometry fits and the simulators
# ---------------------------


def _geometry_programs():
    """name -> (function of arrays, example arguments with a batch of 2): the whole public geometry
    API under ``vmap`` (the fits batch over leading dimensions themselves)."""
    rng = np.random.default_rng(0)
    pts = lambda n: jnp.asarray(rng.normal(size=(2, n, 3)))  # noqa: E731
    T = jc.lie.se3.exp(jnp.asarray(rng.normal(size=(2, 12, 6))))
    d = jnp.asarray(rng.uniform(20.0, 40.0, size=(2, 12)))
    o = jnp.asarray(rng.normal(size=(2, 3)))
    tip = jnp.array([1.0, 2.0, 100.0])
    return {
        "fit_line": (jc.fit_line, (pts(10),)),
        "fit_plane": (jc.fit_plane, (pts(10),)),
        "fit_sphere lm": (lambda P: jc.fit_sphere(P, "lm"), (pts(10),)),
        "fit_sphere kasa": (lambda P: jc.fit_sphere(P, "kasa"), (pts(10),)),
        "fit_cylinder lm": (lambda P: jc.fit_cylinder(P, "lm"), (pts(12),)),
        "fit_cylinder quadric": (lambda P: jc.fit_cylinder(P, "quadric"), (pts(12),)),
        "fit_cube_corner": (jc.fit_cube_corner, (pts(6), pts(6), pts(6))),
        "groove_frame odr": (lambda a, b, c: jc.groove_frame(a, b, c, "odr"), (pts(8), pts(8), o)),
        "groove_frame svd": (lambda a, b, c: jc.groove_frame(a, b, c, "svd"), (pts(8), pts(8), o)),
        "groove_frame odr, no origin": (
            lambda a, b: jc.groove_frame(a, b, None, "odr"),
            (pts(8), pts(8)),
        ),
        "pivot_calibration": (jc.pivot_calibration, (T,)),
        "calibrate_laser plane": (lambda A, B: jc.calibrate_laser(A, B, "plane"), (T, d)),
        "calibrate_laser sphere": (lambda A, B: jc.calibrate_laser(A, B, "sphere"), (T, d)),
        "probe_tips": (jax.vmap(lambda A, M: jc.geometry.probe_tips(A, tip, M)), (T, T[:, 0])),
        "mean_pose": (jax.vmap(jc.geometry.mean_pose), (T,)),
        "tool_frame_from_probe": (
            jax.vmap(lambda A, B, M: jc.tool_frame_from_probe(A, B, None, M, tip)),
            (T, T, T[:, :3]),
        ),
        "laser_points": (
            jax.vmap(lambda A, B: jc.geometry.laser_points(A, tip, tip / 100.0, B)),
            (T, d),
        ),
    }


def _lapack_calls(fn, args) -> list[str]:
    text = jax.jit(fn).lower(*args).as_text()
    return sorted(
        {
            line.split("@")[1].split("(")[0]
            for line in text.splitlines()
            if "custom_call" in line and "lapack" in line.lower() and "@" in line
        }
    )


def test_every_public_geometry_program_is_free_of_lapack():
    programs = _geometry_programs()
    public = {
        n for n in jc.geometry.__all__ if callable(getattr(jc.geometry, n)) and n[0].islower()
    }
    covered = {name.split(" ")[0] for name in programs}
    assert public <= covered, (
        f"geometry entry points missing from this walk: {sorted(public - covered)}"
    )
    found = {name: _lapack_calls(fn, args) for name, (fn, args) in programs.items()}
    assert not any(found.values()), {k: v for k, v in found.items() if v}


def test_parallel_platform_simulation_is_free_of_lapack():
    robot = jc.sim.ParallelRobot.create(jax.random.PRNGKey(0))
    H = jnp.broadcast_to(robot.home, (3, 4, 4))
    assert not _lapack_calls(lambda h: robot.reach(h), (H,))
    sim = lambda k: jc.sim.parallel_robot_dataset(k, robot=robot, n_positions=4, n_attitudes=5)  # noqa: E731
    assert not _lapack_calls(sim, (jax.random.PRNGKey(1),))
