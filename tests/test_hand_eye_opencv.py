"""AX=XB against OpenCV and simulated truth (the lead's acceptance checks of the hand-eye
solvers)."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.lie import se3, so3

CLOSED = ("tsai", "park", "horaud", "andreff", "daniilidis")
CV2 = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}


def opencv_problem(seed, n=10):
    """OpenCV's own test protocol: X rotation 10-50 deg, translation 0.05-0.5 (m), 10 poses."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    X = np.asarray(
        se3.from_rt(
            so3.exp_matrix(axis * np.radians(rng.uniform(10, 50))),
            rng.uniform(0.05, 0.5, 3) * rng.choice([-1, 1], 3),
        )
    )
    Y = np.asarray(se3.random(jax.random.PRNGKey(seed), (), translation_scale=1.0))  # T_base_target
    G = np.asarray(
        se3.random(jax.random.PRNGKey(seed + 1000), (n,), translation_scale=0.5)
    )  # T_base_gripper
    C = np.linalg.inv(G @ X) @ Y  # T_cam_target: G X C = Y
    return G, C, X


def cv2_hand_eye(G, C, method):
    R, t = cv2.calibrateHandEye(
        list(G[:, :3, :3]),
        list(G[:, :3, 3]),
        list(C[:, :3, :3]),
        list(C[:, :3, 3]),
        method=CV2[method],
    )
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t.ravel()
    return T


@pytest.mark.parametrize("seed", [0, 1])
def test_noise_free_closed_forms_match_truth_and_opencv(seed):
    G, C, X = opencv_problem(seed)
    for method in CLOSED + ("lm",):
        r = jc.hand_eye(G, C, method=method)
        np.testing.assert_allclose(r.X, X, atol=1e-9, err_msg=method)
        if method in CV2:
            np.testing.assert_allclose(r.X, cv2_hand_eye(G, C, method), atol=1e-9, err_msg=method)


def test_solve_axxb_on_motions_and_quaternion_sign_flips():
    G, C, X = opencv_problem(3)
    A = np.linalg.inv(G[:-1]) @ G[1:]
    B = C[:-1] @ np.linalg.inv(C[1:])
    for method in CLOSED + ("lm",):
        np.testing.assert_allclose(
            jc.solve_axxb(A, B, method=method).X, X, atol=1e-9, err_msg=method
        )


def test_eye_to_hand_returns_base_cam():
    # Camera fixed in the base frame, target on the gripper: X = T_base_cam.
    G, C, X = opencv_problem(4)
    T_base_cam = X  # reuse a random rigid transform
    T_gripper_target = np.asarray(se3.exp(jnp.array([0.2, -0.1, 0.3, 0.05, 0.02, 0.1])))
    C = np.linalg.inv(T_base_cam) @ G @ T_gripper_target
    r = jc.hand_eye(G, C, setup="eye_to_hand")
    np.testing.assert_allclose(r.X, T_base_cam, atol=1e-9)


# Slow (~40 s of compiles): the fast test_axxb_closed.py runs the same comparison (lm against all
# five closed forms over 200 noisy problems of OpenCV's protocol, and OpenCV's tolerances).
@pytest.mark.slow
def test_lm_at_least_as_accurate_as_the_best_closed_form_over_200_noisy_problems():
    prob = jc.sim.hand_eye_problem(
        jax.random.PRNGKey(7),
        n_poses=10,
        rotation_noise=0.002,
        translation_noise=0.005,
        shape=(200,),
    )
    errs = {}
    for method in ("lm", "park", "tsai"):
        r = jc.hand_eye(prob.T_base_gripper, prob.T_cam_target, method=method)
        errs[method] = np.asarray(jax.vmap(lambda a, b: se3.distance(a, b)[1])(r.X, prob.X))
    best_closed = min(errs[m].mean() for m in ("park", "tsai"))
    assert errs["lm"].mean() <= best_closed * 1.001, {m: e.mean() for m, e in errs.items()}
    # OpenCV's PARK on the same problems reaches the same accuracy (its pairing of motions differs,
    # so the per-problem answers differ at the noise level; the mean error agrees).
    cv = [
        np.linalg.norm(
            cv2_hand_eye(
                np.asarray(prob.T_base_gripper[i]), np.asarray(prob.T_cam_target[i]), "park"
            )[:3, 3]
            - np.asarray(prob.X[i, :3, 3])
        )
        for i in range(200)
    ]
    assert abs(np.mean(cv) - errs["park"].mean()) < 0.1 * np.mean(cv)
    assert errs["lm"].mean() <= np.mean(cv)


def test_degenerate_motions_raise_clear_errors():
    G, C, X = opencv_problem(5)
    # All rotations about one axis (planar robot): translation along it is undetermined.
    Rz = np.asarray(so3.exp_matrix(np.outer(np.linspace(0.2, 1.5, 6), [0, 0, 1.0])))
    Gp = np.tile(np.eye(4), (6, 1, 1))
    Gp[:, :3, :3] = Rz
    Gp[:, :3, 3] = np.random.default_rng(0).normal(size=(6, 3))
    Cp = np.linalg.inv(Gp @ X) @ np.eye(4)
    with pytest.raises(ValueError, match="parallel"):
        jc.hand_eye(Gp, Cp, method="park")
    with pytest.raises(ValueError, match="at least 3"):
        jc.hand_eye(G[:2], C[:2])
    bad = G.copy()
    bad[2, 0, 0] = 2.0
    with pytest.raises(ValueError, match="rigid transform"):
        jc.hand_eye(bad, C)
    nan = C.copy()
    nan[1, 0, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        jc.hand_eye(G, nan)


# Slow (51 s): tests/test_gradients.py checks hand_eye's gradient against central FD in the
# fast suite.
@pytest.mark.slow
def test_gradient_through_the_solution_matches_finite_differences():
    G, C, X = opencv_problem(6)
    C = np.asarray(jc.sim.add_pose_noise(jax.random.PRNGKey(1), C, 1e-3, 1e-3))
    A = np.linalg.inv(G[:-1]) @ G[1:]
    B = C[:-1] @ np.linalg.inv(C[1:])
    # Known noise here (estimated noise, the default, is checked in tests/test_gradients.py).
    f = jax.jit(lambda B: jc.solve_axxb(A, B, noise=(1e-3, 1e-3)).X[0, 3])
    g = jax.grad(f)(B)
    E = np.zeros_like(B)
    E[2, 1, 3] = 1e-6
    fd = (f(B + E) - f(B - E)) / 2e-6
    np.testing.assert_allclose(g[2, 1, 3], fd, rtol=1e-4, atol=1e-9)
