"""AX=YB: exact recovery, agreement with OpenCV's calibrateRobotWorldHandEye (SHAH, LI), accuracy of
the joint refinement against OpenCV over 200 simulated cells, degeneracy, validation, batching and
implicit gradients."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.lie import se3

N = 20
CV_METHODS = {"shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}


def exact_problem(key, n=N):
    """Random ``X``, ``Y`` (mm), random ``A`` and the exact ``B = Y^-1 A X``."""
    kx, ky, ka = jax.random.split(key, 3)
    X = se3.random(kx, (), 100.0)
    Y = se3.random(ky, (), 1000.0)
    A = se3.random(ka, (n,), 500.0)
    return A, se3.inverse(Y) @ A @ X, X, Y


def cv2_axyb(A, B, method):
    """OpenCV on ``A_i X = Y B_i``: its ``A X = Z B`` with ``A = T_cam_world`` (world2cam), ``X =
    T_world_base`` (base2world), ``Z = T_cam_gripper`` (gripper2cam), ``B = T_gripper_base``
    (base2gripper), so our (A, B, X, Y) are exactly its (A, B, X, Z)."""
    A, B = np.asarray(A), np.asarray(B)
    R_bw, t_bw, R_gc, t_gc = cv2.calibrateRobotWorldHandEye(
        list(A[:, :3, :3]),
        list(A[:, :3, 3:4]),
        list(B[:, :3, :3]),
        list(B[:, :3, 3:4]),
        method=CV_METHODS[method],
    )
    X, Y = np.eye(4), np.eye(4)
    X[:3, :3], X[:3, 3] = R_bw, t_bw.ravel()
    Y[:3, :3], Y[:3, 3] = R_gc, t_gc.ravel()
    return X, Y


def pose_error(T, T_true):
    """(rotation angle in rad, translation distance)."""
    a, d = se3.distance(jnp.asarray(T), jnp.asarray(T_true))
    return np.asarray(a), np.asarray(d)


@pytest.mark.parametrize("method", ["shah", "li", "lm"])
def test_noise_free_recovery(method):
    A, B, X, Y = exact_problem(jax.random.PRNGKey(0))
    r = jc.solve_axyb(A, B, method=method, unit="mm")
    assert r.status == "ok" and r.method == method and r.unit == "mm"
    for T, T_true in ((r.X, X), (r.Y, Y)):
        np.testing.assert_allclose(np.asarray(T)[:3, :3], np.asarray(T_true)[:3, :3], atol=1e-9)
        np.testing.assert_allclose(
            np.asarray(T)[:3, 3], np.asarray(T_true)[:3, 3], atol=1e-9 * 1000
        )
    assert r.covariance.shape == (12, 12) and r.std.shape == (12,)
    assert float(r.residual_rms_rotation) < 1e-9 and float(r.residual_rms_translation) < 1e-6
    assert int(r.num_used) == N and int(r.num_rejected) == 0 and bool(np.all(r.inliers))
    assert int(r.rank) == 12


@pytest.mark.parametrize("noise", [0.0, 1.0])
@pytest.mark.parametrize("method", ["shah", "li"])
def test_closed_forms_match_opencv(method, noise):
    """Same data, same algorithm: OpenCV's numbers to 1e-9 with and without noise."""
    cell = jc.sim.robot_world_cell(
        jax.random.PRNGKey(1),
        N,
        noise_rotation=np.radians(0.1) * noise,
        noise_translation=0.5 * noise,
    )
    A = cell.T_cam_world
    B = se3.inverse(cell.T_base_gripper)
    X_cv, Y_cv = cv2_axyb(A, B, method)
    r = jc.solve_axyb(A, B, method=method, unit="mm")
    for T, T_cv in ((r.X, X_cv), (r.Y, Y_cv)):
        np.testing.assert_allclose(np.asarray(T)[:3, :3], T_cv[:3, :3], atol=1e-9)
        np.testing.assert_allclose(np.asarray(T)[:3, 3], T_cv[:3, 3], atol=1e-9 * 1000)
    if noise == 0.0:  # and both are right
        np.testing.assert_allclose(np.asarray(r.X), np.asarray(se3.inverse(cell.Y)), atol=1e-8)
        np.testing.assert_allclose(np.asarray(r.Y), np.asarray(se3.inverse(cell.X)), atol=1e-8)


@pytest.mark.parametrize("n", [3, 4, 5])
def test_li_noise_free_few_poses_matches_opencv(n):
    """Li with 3-5 poses (mm): its normal equations are ill-conditioned (smallest eigenvalue ~1e-7
    at unit diagonal); a fixed 1e-13 ridge on them biased R_X by 1.8e-7 rad at N = 3 (OpenCV's
    least squares: 1e-13). Ground truth and OpenCV LI to 1e-9."""
    A, B, X, Y = exact_problem(jax.random.PRNGKey(10 + n), n)
    X_cv, Y_cv = cv2_axyb(A, B, "li")
    r = jc.solve_axyb(A, B, method="li")
    for T, T_true, T_cv in ((r.X, X, X_cv), (r.Y, Y, Y_cv)):
        a, d = pose_error(T, T_true)
        a_cv, d_cv = pose_error(T_cv, T_true)
        assert a_cv < 1e-9 and d_cv < 1e-9 * 1000  # OpenCV is right here
        assert a < 1e-9 and d < 1e-9 * 1000, (n, a, d)


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_robot_world_hand_eye_noise_free(setup):
    cell = jc.sim.robot_world_cell(
        jax.random.PRNGKey(2), N, setup=setup, noise_rotation=0.0, noise_translation=0.0
    )
    r = jc.robot_world_hand_eye(cell.T_base_gripper, cell.T_cam_world, setup=setup, unit="mm")
    assert r.status == "ok"
    for T, T_true in ((r.X, cell.X), (r.Y, cell.Y)):
        a, d = pose_error(T, T_true)
        assert a < 1e-9 and d < 1e-9 * 1000
    text = r.summary()
    assert "X =" in text and "Y =" in text and "mm" in text


# Slow (53 s): the 200-cell statistical comparison; the noise-free recovery and batch tests
# cover AX=YB in the fast suite.
@pytest.mark.slow
def test_accuracy_against_opencv_over_200_cells():
    """Closed forms as accurate as OpenCV's (the same numbers in OpenCV's arrangement); the joint LM
    at least as accurate as both OpenCV methods, on average, for every error measure."""
    cells = jc.sim.robot_world_cell(jax.random.PRNGKey(3), N, batch=(200,))
    r = jc.robot_world_hand_eye(cells.T_base_gripper, cells.T_cam_world, unit="mm")
    assert np.all(r.ok)
    lm = {"X": pose_error(r.X, cells.X), "Y": pose_error(r.Y, cells.Y)}
    # OpenCV's frames too: T_world_base = Y^-1 and T_cam_gripper = X^-1.
    lm_inv = {
        "X": pose_error(se3.inverse(r.X), se3.inverse(cells.X)),
        "Y": pose_error(se3.inverse(r.Y), se3.inverse(cells.Y)),
    }
    A = np.asarray(cells.T_cam_world)
    B = np.asarray(se3.inverse(cells.T_base_gripper))
    for method in CV_METHODS:
        errs = {"X": [], "Y": []}
        errs_inv = {"X": [], "Y": []}
        for k in range(200):
            Xc, Yc = cv2_axyb(A[k], B[k], method)  # Xc = T_world_base, Yc = T_cam_gripper
            errs["X"].append(pose_error(np.linalg.inv(Yc), cells.X[k]))
            errs["Y"].append(pose_error(np.linalg.inv(Xc), cells.Y[k]))
            errs_inv["X"].append(pose_error(Yc, se3.inverse(cells.X[k])))
            errs_inv["Y"].append(pose_error(Xc, se3.inverse(cells.Y[k])))
        for name in ("X", "Y"):
            cv_rot, cv_t = np.mean(errs[name], axis=0)
            assert lm[name][0].mean() <= cv_rot, (method, name, "rotation")
            assert lm[name][1].mean() <= cv_t, (method, name, "translation")
            assert lm_inv[name][1].mean() <= np.mean(errs_inv[name], axis=0)[1], (
                method,
                name,
                "opencv frame",
            )


def planar_problem(n=N):
    """Robot motions all about one axis (z) plus translations: X and Y are not determined."""
    ang = jnp.linspace(0.1, 2.0, n)
    A = jax.vmap(lambda a: se3.exp(jnp.array([0.0, 0.0, a, 100.0 * a, 20.0 * a, 5.0])))(ang)
    X = se3.random(jax.random.PRNGKey(4), (), 50.0)
    Y = se3.random(jax.random.PRNGKey(5), (), 500.0)
    return A, se3.inverse(Y) @ A @ X


def test_degenerate_motions_are_refused():
    A, B = planar_problem()
    with pytest.raises(ValueError, match="single axis"):
        jc.solve_axyb(A, B, unit="mm")
    # Batches (and jit/vmap) report it in the status instead of raising.
    good_A, good_B, _, _ = exact_problem(jax.random.PRNGKey(0))
    r = jc.solve_axyb(jnp.stack([A, good_A]), jnp.stack([B, good_B]), unit="mm")
    assert r.status[0].startswith("degenerate") and r.status[1] == "ok"


def test_input_validation():
    A, B, _, _ = exact_problem(jax.random.PRNGKey(6), 5)
    with pytest.raises(ValueError, match="at least 3"):
        jc.solve_axyb(A[:2], B[:2])
    with pytest.raises(ValueError, match="same shape"):
        jc.solve_axyb(A, B[:4])
    with pytest.raises(ValueError, match="NaN"):
        jc.solve_axyb(A.at[1, 0, 3].set(jnp.nan), B)
    with pytest.raises(ValueError, match="not a rigid transform"):
        jc.solve_axyb(A.at[1, 0, 0].set(2.0), B)
    with pytest.raises(ValueError, match="method"):
        jc.solve_axyb(A, B, method="tsai")
    with pytest.raises(ValueError, match="noise"):
        jc.solve_axyb(A, B, noise=(0.0, 1.0))
    with pytest.raises(ValueError, match="init"):
        jc.solve_axyb(A, B, init="park")
    with pytest.raises(ValueError, match="setup"):
        jc.robot_world_hand_eye(A, B, setup="eye_on_base")
    for steps in (0, -1):
        with pytest.raises(ValueError, match="solve_axyb: max_steps must be an integer >= 1"):
            jc.solve_axyb(A, B, max_steps=steps)
        with pytest.raises(ValueError, match="robot_world_hand_eye: max_steps must be"):
            jc.robot_world_hand_eye(A, B, max_steps=steps)


def test_batch_matches_single_calls():
    cells = jc.sim.robot_world_cell(jax.random.PRNGKey(7), N, batch=(3,))
    rb = jc.robot_world_hand_eye(cells.T_base_gripper, cells.T_cam_world, unit="mm")
    assert rb.X.shape == (3, 4, 4) and rb.covariance.shape == (3, 12, 12)
    assert "batch of 3" in rb.summary()
    for k in range(3):
        r1 = jc.robot_world_hand_eye(cells.T_base_gripper[k], cells.T_cam_world[k], unit="mm")
        np.testing.assert_allclose(np.asarray(rb.X[k]), np.asarray(r1.X), atol=1e-9)
        np.testing.assert_allclose(np.asarray(rb.std[k]), np.asarray(r1.std), rtol=1e-6)


@pytest.mark.slow
def test_rough_guess_reaches_the_same_optimum():
    """From a guess several degrees and centimetres off, the same optimum as from Shah's start (with
    the noise given, so both solve the same weighted problem)."""
    cell = jc.sim.robot_world_cell(jax.random.PRNGKey(7), N)
    noise = (cell.noise_rotation, cell.noise_translation)
    off = se3.exp(jnp.array([0.05, -0.08, 0.06, 20.0, -10.0, 15.0]))
    guess = (cell.X @ off, cell.Y @ se3.inverse(off))
    r1 = jc.robot_world_hand_eye(cell.T_base_gripper, cell.T_cam_world, noise=noise, unit="mm")
    r2 = jc.robot_world_hand_eye(
        cell.T_base_gripper, cell.T_cam_world, noise=noise, init=guess, unit="mm"
    )
    assert r1.status == "ok" and r2.status == "ok"
    assert abs(float(r1.noise_variance) - 1.0) < 1e-12  # known noise: s^2 = 1
    np.testing.assert_allclose(np.asarray(r2.X), np.asarray(r1.X), atol=1e-8)
    np.testing.assert_allclose(np.asarray(r2.Y), np.asarray(r1.Y), atol=1e-8)


def _directional_check(f, B, key):
    """Compare ``jax.grad`` with central finite differences along a random direction of the
    translations and one of the rotations (``B Exp(s w)``) of ``B``."""
    k1, k2 = jax.random.split(key)
    g = jax.grad(f)(B)
    d = jnp.zeros_like(B).at[:, :3, 3].set(jax.random.normal(k1, B.shape[:-2] + (3,)))
    h = 1e-3
    fd = (f(B + h * d) - f(B - h * d)) / (2 * h)
    np.testing.assert_allclose(float(jnp.sum(g * d)), float(fd), rtol=1e-5, atol=1e-8)
    w = jax.random.normal(k2, B.shape[:-2] + (3,))

    def rotated(s):
        return B @ se3.exp(jnp.concatenate([s * w, jnp.zeros_like(w)], -1))

    h = 1e-5
    fd = (f(rotated(h)) - f(rotated(-h))) / (2 * h)
    # d/ds B Exp(s w) at 0 is B hat(w): the chain rule through the matrix entries.
    dB = jax.jvp(rotated, (0.0,), (1.0,))[1]
    np.testing.assert_allclose(float(jnp.sum(g * dB)), float(fd), rtol=1e-5, atol=1e-8)


@pytest.mark.slow
def test_gradient_through_the_solution():
    """Implicit gradients agree with finite differences, on noise-free and on noisy data, with the
    noise given (with the noise scales estimated, the gradient holds those estimates constant)."""
    cell = jc.sim.robot_world_cell(jax.random.PRNGKey(8), N)
    G = cell.T_base_gripper
    noise = (cell.noise_rotation, cell.noise_translation)
    f = lambda C: jc.robot_world_hand_eye(G, C, noise=noise).X[0, 3]  # noqa: E731
    _directional_check(f, cell.T_cam_world_true, jax.random.PRNGKey(9))
    g = lambda C: jc.robot_world_hand_eye(G, C, noise=noise).Y[1, 2]  # noqa: E731
    _directional_check(g, cell.T_cam_world, jax.random.PRNGKey(10))


def test_li_normal_equations_match_the_dense_least_squares():
    # Li's 12N x 24 system written out in numpy (independent of the Kronecker-sum assembly), solved
    # by numpy's SVD least squares; the rotations projected the same way (nearest rotation with
    # det's sign), on noisy weighted data where the solution depends on every row.
    from jaxcal.handeye import _axyb_closed as closed

    A, B, _, _ = exact_problem(jax.random.PRNGKey(41), n=12)
    rng = np.random.default_rng(0)
    A = np.asarray(A) @ np.asarray(se3.exp(jnp.asarray(rng.normal(0, 2e-3, (12, 6)))))
    B = np.asarray(B)
    w = rng.uniform(0.2, 1.0, 12)
    rows, rhs = [], []
    for Ai, Bi, wi in zip(A, B, w, strict=True):
        RA, tA, RB, tB = Ai[:3, :3], Ai[:3, 3], Bi[:3, :3], Bi[:3, 3]
        rot = np.hstack([np.kron(RA, np.eye(3)), -np.kron(np.eye(3), RB.T), np.zeros((9, 6))])
        tr = np.hstack([np.zeros((3, 9)), np.kron(np.eye(3), tB[None]), -RA, np.eye(3)])
        rows += [np.sqrt(wi) * rot, np.sqrt(wi) * tr]
        rhs += [np.zeros(9), np.sqrt(wi) * tA]
    x = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]

    def nearest(M):
        U, _, Vt = np.linalg.svd(np.sign(np.linalg.det(M)) * M)
        return U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt

    X, Y = (np.asarray(T) for T in closed.li(jnp.asarray(A), jnp.asarray(B), jnp.asarray(w)))
    np.testing.assert_allclose(X[:3, :3], nearest(x[:9].reshape(3, 3)), atol=1e-10)
    np.testing.assert_allclose(Y[:3, :3], nearest(x[9:18].reshape(3, 3)), atol=1e-10)
    np.testing.assert_allclose(X[:3, 3], x[18:21], atol=1e-9)
    np.testing.assert_allclose(Y[:3, 3], x[21:24], atol=1e-9)


def test_unit_label_compiles_nothing_new():
    # The unit is a label for reports (issue 19): set outside the compiled program.
    from jaxcal.handeye import _axyb

    A, B, X, Y = exact_problem(jax.random.PRNGKey(0))
    r_mm = jc.solve_axyb(A, B, method="lm", unit="mm")
    programs = _axyb._run.fast._cache_size()
    r_m = jc.solve_axyb(A, B, method="lm", unit="metre")
    assert _axyb._run.fast._cache_size() == programs
    assert (r_mm.unit, r_m.unit) == ("mm", "metre")
    np.testing.assert_array_equal(np.asarray(r_mm.X), np.asarray(r_m.X))
    assert np.abs(np.asarray(r_m.X) - np.asarray(X)).max() < 1e-6
