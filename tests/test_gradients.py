"""Implicit gradients through every family's solve equal central differences of the same call.

Default options (estimated noise): ``jax.grad`` of a scalar of the result with respect to a
manifold perturbation of the data, ``T_k -> T_k exp(t e)`` (poses) or ``p -> p + t e`` (points),
against ``(f(h) - f(-h)) / 2h`` of the very same function. The noise weights are estimated from the
data inside the call, so an exact gradient must carry their derivative too (the driver's
``noise_groups`` keeps it).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.lie import se3

KEY = jax.random.PRNGKey(7)
REL = 1e-4


def _perturb(T, k, e, t):
    """``T`` with pose ``k`` moved on the manifold by ``t e`` (right perturbation)."""
    return T.at[k].set(T[k] @ se3.exp(t * e))


_COMPILED = {}


def _compiled(f):
    """One jitted value-and-gradient program per scalar function (shared by the tests using it): the
    central differences read its values, so a check compiles one program, not two."""
    if f not in _COMPILED:
        _COMPILED[f] = jax.jit(jax.value_and_grad(f))
    return _COMPILED[f]


def _check(f, h, *args):
    """``f(t, *args)`` a scalar of a solve on data perturbed by ``t``: compare its AD and FD slopes
    (``args`` such as the perturbation direction are arguments, so one compilation serves
    several)."""
    value_and_grad = _compiled(f)
    ad = float(value_and_grad(0.0, *args)[1])
    fd = float((value_and_grad(h, *args)[0] - value_and_grad(-h, *args)[0]) / (2 * h))
    scale = max(abs(fd), abs(ad), 1e-12)
    assert abs(ad - fd) <= REL * scale + 1e-9, (ad, fd)
    assert abs(fd) > 1e-8, "the perturbation must move the answer (else the check proves nothing)"
    return ad, fd


E_ROT = jnp.array([0.3, -0.5, 0.8, 0.0, 0.0, 0.0])
E_TRANS = jnp.array([0.0, 0.0, 0.0, 0.6, 0.2, -0.7])


@pytest.fixture(scope="module")
def hand_eye_data():
    p = jc.sim.hand_eye_problem(
        KEY, n_poses=10, rotation_noise=np.radians(0.2), translation_noise=0.5, scale=1000.0
    )
    return p.T_base_gripper, p.T_cam_target


def _hand_eye_scalar(t, e, G, C):
    r = jc.hand_eye(G, _perturb(C, 3, e, t))
    return r.X[0, 3] + 100.0 * r.X[1, 2]


@pytest.mark.parametrize("e,h,what", [(E_ROT, 1e-5, "rotation"), (E_TRANS, 1e-3, "translation")])
def test_hand_eye_gradient_estimated_noise(hand_eye_data, e, h, what):
    _check(_hand_eye_scalar, h, e, *hand_eye_data)


@pytest.fixture(scope="module")
def eye_to_hand_data():
    # 12 poses eye-to-hand: the default noise model is "robot" (the camera's variances and the
    # robot's rotation noise estimated together by the driver's variance components).
    cells = jc.study.hand_eye_cells(KEY, 1, setup="eye_to_hand", n_poses=12)
    return jnp.asarray(cells.T_base_gripper[0]), jnp.asarray(cells.T_cam_target[0])


def _eye_to_hand_scalar(t, e, G, C):
    r = jc.hand_eye(_perturb(G, 5, e, t), C, setup="eye_to_hand")
    return r.X[0, 3] + 100.0 * r.X[1, 2]


# Slow (~40 s of compiles on one core); the driver's variance components have a fast central-
# difference test of their own (tests/test_solve.py).
@pytest.mark.slow
def test_hand_eye_gradient_eye_to_hand_robot_noise_model(eye_to_hand_data):
    # A robot pose moved: it enters the residuals and the robot-noise components' Jacobians.
    _check(_eye_to_hand_scalar, 1e-5, E_ROT, *eye_to_hand_data)


def _closed_form_robot_side(t, e, G, C, method):
    X = jc.hand_eye(_perturb(G, 5, e, t), C, method=method).X
    return X[0, 3] + 100.0 * X[1, 2]


# The robot side: the closed forms solve their translation (and Tsai his rotation) with N^+ b,
# N built from the robot's rotations; reverse mode through its Jacobi sweeps once gave NaN here
# (the sensor side, which enters only through b, was always right).
@pytest.mark.parametrize(
    "method",
    ["park", "tsai", *(pytest.param(m, marks=pytest.mark.slow) for m in ("horaud", "andreff"))],
)
def test_closed_form_gradient_on_the_robot_side(hand_eye_data, method):
    f = jax.tree_util.Partial(_closed_form_robot_side, method=method)
    _compiled_f = _COMPILED.setdefault(method, jax.jit(jax.value_and_grad(f)))
    G, C = hand_eye_data
    for e in (E_ROT, E_TRANS):
        ad = float(_compiled_f(0.0, e, G, C)[1])
        h = 1e-5 if e is E_ROT else 1e-3
        fd = float((_compiled_f(h, e, G, C)[0] - _compiled_f(-h, e, G, C)[0]) / (2 * h))
        assert np.isfinite(ad) and abs(ad - fd) <= REL * max(abs(fd), 1e-12) + 1e-9, (ad, fd)
        assert abs(fd) > 1e-8


@pytest.mark.slow
def test_solve_axxb_gradient_on_the_robot_side(hand_eye_data):
    # Its default start (Park) feeds the optimistix solve, whose implicit gradient ignores the
    # start, but a NaN in the start's own derivative used to reach the result (0 * NaN).
    G, C = hand_eye_data
    i, j = np.arange(9), np.arange(1, 10)

    def f(t):
        Gp = _perturb(G, 4, E_ROT + 0.01 * E_TRANS, t)
        return jc.solve_axxb(se3.inverse(Gp[i]) @ Gp[j], C[i] @ se3.inverse(C[j])).X[0, 3]

    _check(f, 1e-5)


@pytest.mark.slow
def test_solve_axxb_gradient_estimated_noise(hand_eye_data):
    G, C = hand_eye_data
    i, j = np.arange(9), np.arange(1, 10)

    def f(t):
        Cp = _perturb(C, 4, E_TRANS + E_ROT * 0.01, t)
        A = se3.inverse(G[i]) @ G[j]
        B = Cp[i] @ se3.inverse(Cp[j])
        return jc.solve_axxb(A, B).X[2, 3]

    _check(f, 1e-3)


@pytest.mark.slow
def test_robot_world_gradient_estimated_noise():
    cell = jc.sim.robot_world_cell(KEY, 10)

    def f(t):
        r = jc.robot_world_hand_eye(cell.T_base_gripper, _perturb(cell.T_cam_world, 2, E_TRANS, t))
        return r.X[1, 3] + r.Y[0, 3]

    _check(f, 1e-3)


@pytest.mark.slow
@pytest.mark.parametrize(
    "direction, h",
    # h per direction, where the central difference is within 1e-5 of its limit (the rotation's
    # curvature is the larger). With the driver's rtol 1e-14 the answer had jumped by 2.7e-8 at
    # random t (the last steps' accept/reject decided by rounding) and this check failed at
    # h = 1e-2 (2.3e-4); AX=YB's refine stops at 1e-12 now, and the jumps are gone (measured: a
    # quadratic fits 61 values of t in [-3e-3, 3e-3] to 7e-12).
    [(E_ROT, 1e-4), (E_TRANS, 1e-3)],
    ids=["rotation", "translation"],
)
def test_axbycz_gradient_estimated_noise(direction, h):
    # The cell has no held-still groups, so the start is the Kronecker form: its null vector's
    # derivative reaches the answer through the noise weights estimated at the start (the rotation
    # direction; the translations do not enter the Kronecker system). Held constant, it was 21 %
    # off (2.107 against 2.652).
    cell = jc.sim.multi_robot_cell(KEY, 16)

    def f(t, e):
        r = jc.solve_axbycz(cell.A, _perturb(cell.B, 5, e, t), cell.C)
        return r.Z[2, 3] + r.X[0, 3]

    _check(f, h, direction)


def test_groove_odr_gradient():
    T = se3.from_rt(
        jc.lie.so3.exp_matrix(jnp.array([0.4, -1.1, 2.0])), jnp.array([40.0, -25.0, 950.0])
    )
    scene = jc.sim.groove_plate(KEY, T, n_per_groove=10, noise_rms=0.05)
    e = jnp.array([0.3, -0.2, 0.9])

    def f(t):
        fr = jc.groove_frame(
            scene.points_x.at[4].add(t * e), scene.points_y, scene.origin, method="odr"
        )
        return fr.T[0, 0] + fr.T[1, 3]

    _check(f, 1e-4)


def test_cylinder_lm_gradient():
    P = jc.sim.cylinder_points(
        KEY, jnp.array([1.0, 2.0, 3.0]), jnp.array([0.2, 0.1, 1.0]), 25.0, n=40, arc=2.0, noise=0.02
    )
    e = jnp.array([0.5, -0.4, 0.3])

    def f(t):
        return jc.fit_cylinder(P.at[7].add(t * e), method="lm").radius

    _check(f, 1e-4)


def _eager_slope(f, T, idx, h=1e-6):
    """Central difference of the eager call ``f(T)`` along one matrix entry of ``T``: the eager
    boundary snaps the moved pose back onto SE(3), so this is the derivative a user measures."""
    E = np.zeros(T.shape)
    E[idx] = h
    return (float(f(jnp.asarray(T) + E)) - float(f(jnp.asarray(T) - E))) / (2 * h)


def test_traced_pose_check_has_the_eager_snaps_derivative():
    # The eager boundary (_checks.rigid_poses) snaps each pose onto SE(3): its derivative along any
    # 4x4 direction, by central differences of the numpy snap, is what a traced call must carry.
    from jaxcal import _checks

    T = np.asarray(jc.lie.se3.exp(jnp.array([[0.4, -1.1, 2.0, 10.0, -5.0, 30.0]] * 2)))
    dT = np.random.default_rng(0).normal(size=T.shape)  # off SE(3): every entry moves
    _, tangent = jax.jvp(lambda T: _checks.rigid_poses("T", T)[0], (jnp.asarray(T),), (dT,))
    h = 1e-6
    fd = (_checks.rigid_poses("T", T + h * dT)[0] - _checks.rigid_poses("T", T - h * dT)[0]) / (
        2 * h
    )
    np.testing.assert_allclose(np.asarray(tangent), fd, atol=1e-8)
    # On-manifold tangents T hat(xi) pass unchanged.
    on = T @ np.asarray(jax.vmap(jax.jacfwd(jc.lie.se3.exp))(jnp.zeros((2, 6))) @ np.ones(6))
    _, tangent = jax.jvp(lambda T: _checks.rigid_poses("T", T)[0], (jnp.asarray(T),), (on,))
    np.testing.assert_allclose(np.asarray(tangent), on, atol=1e-12)


@pytest.mark.slow  # 20-35 s of compiles
@pytest.mark.parametrize("method", ["park", "lm"])
def test_gradient_in_pose_entries_is_that_of_the_eager_call(hand_eye_data, method):
    # DESIGN.md: jax.grad with respect to the data "agrees with finite differences". In a rotation
    # entry alone (a direction off SE(3)) it did not: eagerly the moved pose is snapped back onto
    # SE(3), traced it was not, so the gradient was that of another function (park: -2.06 against
    # -4.26 for one entry). Translation entries always agreed; bottom-row entries have none.
    G, C = hand_eye_data

    def f(C):
        X = jc.hand_eye(G, C, method=method).X
        return X[0, 3] + 100.0 * X[1, 2]

    g = jax.jit(jax.grad(f))(C)
    for idx in [(3, 0, 0), (3, 1, 2), (3, 2, 1), (6, 0, 3), (3, 3, 1)]:
        fd = _eager_slope(f, np.asarray(C), idx)
        assert abs(float(g[idx]) - fd) <= 1e-5 * max(abs(fd), 1.0), (idx, float(g[idx]), fd)
    # The rotation entries' gradient lies in the tangent space: R^T dR is skew.
    R = np.asarray(C[3, :3, :3])
    M = R.T @ np.asarray(g[3, :3, :3])
    assert np.abs(M + M.T).max() <= 1e-9 * np.abs(M).max()


def test_grad_of_a_batch_with_one_nonfinite_problem():
    """NaN in one pose of one problem of a batch: the forward solve marks that problem NONFINITE;
    ``jax.grad`` through the batch raised (lineax: 'A linear solver returned non-finite output',
    the implicit adjoint's solve checked over the whole vmapped batch) for hand_eye(lm) and
    robot_world_hand_eye. Now the clean problems' gradients are those of the batch without the bad
    problem (to 1e-9 relative), and the bad problem's is non-finite, not hidden."""
    prob = jc.sim.hand_eye_problem(
        KEY, n_poses=8, rotation_noise=1e-3, translation_noise=5e-4, shape=(3,)
    )
    G, C = prob.T_base_gripper, prob.T_cam_target
    C_bad = C.at[1, 2, 0, 3].set(jnp.nan)
    for name, solve in (
        ("hand_eye", lambda G, C: jc.hand_eye(G, C, robust=None)),
        ("robot_world", jc.robot_world_hand_eye),
    ):

        def f(C, G=G, solve=solve):
            return jnp.sum(solve(G, C).X[..., :3, 3])

        g_bad = np.asarray(jax.grad(f)(C_bad))
        g_clean = np.asarray(jax.grad(f)(C))
        assert np.all(np.isfinite(g_clean)), name
        assert not np.all(np.isfinite(g_bad[1])), name
        for k in (0, 2):
            np.testing.assert_allclose(g_bad[k], g_clean[k], rtol=1e-9, atol=1e-12, err_msg=name)
