"""Lie-group core: properties (hypothesis), singular points, and a cross-check against scipy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

import jaxcal  # noqa: F401  (enables float64)
from jaxcal.lie import dualquat, se3, so3

SETTINGS = settings(max_examples=60, deadline=None)

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False, width=64)
vec3 = arrays(np.float64, (3,), elements=finite)
vec4 = arrays(np.float64, (4,), elements=finite).filter(lambda q: np.linalg.norm(q) > 1e-3)
angle = st.floats(0.0, np.pi, allow_nan=False)


def unit(v):
    return v / np.linalg.norm(v)


def pose_from(axis, ang, t):
    axis = unit(axis) if np.linalg.norm(axis) > 1e-6 else np.array([1.0, 0.0, 0.0])
    return se3.from_rt(so3.exp_matrix(axis * ang), 10.0 * t)


# jit once: hypothesis then runs compiled code for every example.
se3_roundtrip = jax.jit(lambda T: se3.exp(se3.log(T)))
so3_roundtrip = jax.jit(lambda w: so3.log(so3.exp(w)))
dq_product = jax.jit(
    lambda A, B: dualquat.to_se3(dualquat.mul(dualquat.from_se3(A), dualquat.from_se3(B)))
)


@SETTINGS
@given(vec3, angle, vec3)
def test_se3_exp_log_roundtrip(axis, ang, t):
    T = pose_from(axis, ang, t)
    np.testing.assert_allclose(se3_roundtrip(T), T, atol=1e-12)


def test_se3_exp_log_roundtrip_random_and_near_pi():
    key = jax.random.PRNGKey(0)
    T = se3.random(key, (200,), translation_scale=5.0)
    np.testing.assert_allclose(se3_roundtrip(T), T, atol=1e-12)
    axes = jax.random.normal(jax.random.PRNGKey(1), (200, 3))
    axes = axes / jnp.linalg.norm(axes, axis=-1, keepdims=True)
    for ang in (np.pi, np.pi - 1e-12, np.pi - 1e-8, np.pi - 1e-4, 1e-12, 0.0):
        T = se3.from_rt(so3.exp_matrix(axes * ang), 3.0 * axes)
        np.testing.assert_allclose(se3_roundtrip(T), T, atol=1e-12)


@SETTINGS
@given(vec3, st.floats(0.0, np.pi - 1e-6))
def test_so3_log_exp_roundtrip(axis, ang):
    w = (unit(axis) if np.linalg.norm(axis) > 1e-6 else np.array([0.0, 0.0, 1.0])) * ang
    np.testing.assert_allclose(so3_roundtrip(w), w, atol=1e-11)


@SETTINGS
@given(vec3, angle, vec3, vec3, angle, vec3, vec3, angle, vec3)
def test_group_axioms(a1, g1, t1, a2, g2, t2, a3, g3, t3):
    A, B, C = pose_from(a1, g1, t1), pose_from(a2, g2, t2), pose_from(a3, g3, t3)
    np.testing.assert_allclose(
        se3.compose(se3.compose(A, B), C), se3.compose(A, se3.compose(B, C)), atol=1e-10
    )
    np.testing.assert_allclose(se3.compose(A, se3.inverse(A)), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(se3.compose(se3.identity(), A), A, atol=1e-15)
    np.testing.assert_allclose(se3.inverse(A), np.linalg.inv(np.asarray(A)), atol=1e-10)


@SETTINGS
@given(vec3, angle, vec3, vec3, angle, vec3)
def test_dualquat_product_is_matrix_product(a1, g1, t1, a2, g2, t2):
    A, B = pose_from(a1, g1, t1), pose_from(a2, g2, t2)
    np.testing.assert_allclose(dq_product(A, B), np.asarray(A) @ np.asarray(B), atol=1e-11)
    np.testing.assert_allclose(dualquat.to_se3(dualquat.from_se3(A)), A, atol=1e-12)


@SETTINGS
@given(vec4)
def test_quaternion_sign_invariance(q):
    q = q / np.linalg.norm(q)
    np.testing.assert_allclose(so3.to_matrix(q), so3.to_matrix(-q), atol=1e-14)
    np.testing.assert_allclose(so3.log(q), so3.log(-q), atol=1e-12)
    qc = so3.from_matrix(so3.to_matrix(q))
    assert qc[0] >= 0.0
    np.testing.assert_allclose(np.abs(np.dot(qc, q)), 1.0, atol=1e-12)
    np.testing.assert_allclose(so3.normalize(-q), so3.normalize(q), atol=1e-14)
    dq = dualquat.from_qt(q, np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(dualquat.to_se3(dq), dualquat.to_se3(-dq), atol=1e-13)


@jax.jit
def _jacobians(w, xi):
    return (
        jax.jacfwd(so3.exp)(w),
        jax.jacrev(so3.exp)(w),
        jax.jacfwd(so3.exp_matrix)(w),
        jax.jacfwd(lambda v: so3.log(so3.exp(v)))(w),
        jax.jacrev(lambda v: so3.log_matrix(so3.exp_matrix(v)))(w),
        jax.jacfwd(lambda v: se3.log(se3.exp(v)))(xi),
        jax.jacrev(lambda v: se3.log(se3.exp(v)))(xi),
        jax.jacfwd(so3.left_jacobian)(w),
        jax.jacfwd(so3.left_jacobian_inverse)(w),
        jax.jacfwd(lambda v: so3.log(so3.from_matrix(so3.exp_matrix(v))))(w),
    )


@pytest.mark.parametrize("ang", [0.0, 1e-9, 1e-4, np.pi - 1e-6, np.pi - 1e-9, np.pi])
def test_gradients_finite_at_singular_points(ang):
    axis = unit(np.array([0.3, -0.5, 0.8]))
    w = axis * ang
    xi = np.concatenate([w, [0.1, 0.2, 0.3]])
    for jac in _jacobians(w, xi):
        assert np.all(np.isfinite(jac))
    # log∘exp is the identity below pi, so its Jacobian is I there.
    if ang < 3.0:
        np.testing.assert_allclose(
            jax.jacfwd(lambda v: so3.log(so3.exp(v)))(w), np.eye(3), atol=1e-9
        )


def test_gradient_of_log_matches_finite_differences_near_pi():
    q = so3.exp(unit(np.array([1.0, 2.0, -0.5])) * (np.pi - 1e-3))
    f = lambda q: so3.log(q)  # noqa: E731
    J = jax.jacfwd(f)(q)
    eps = 1e-7
    fd = np.stack([(f(q + eps * e) - f(q - eps * e)) / (2 * eps) for e in np.eye(4)], -1)
    np.testing.assert_allclose(J, fd, atol=1e-6)


def test_against_scipy():
    key = jax.random.PRNGKey(3)
    q = so3.random(key, (100,))
    rot = Rotation.from_quat(np.asarray(q)[:, [1, 2, 3, 0]])  # scipy is scalar-last
    np.testing.assert_allclose(so3.to_matrix(q), rot.as_matrix(), atol=1e-14)
    np.testing.assert_allclose(so3.log(q), rot.as_rotvec(), atol=1e-12)
    np.testing.assert_allclose(so3.exp_matrix(rot.as_rotvec()), rot.as_matrix(), atol=1e-13)
    sq = rot.as_quat()[:, [3, 0, 1, 2]]
    sq = np.where(sq[:, :1] < 0, -sq, sq)
    np.testing.assert_allclose(so3.from_matrix(rot.as_matrix()), sq, atol=1e-13)
    # Exact 180-degree rotations (trace = -1), where arccos-based extractions fail.
    for axis in (np.eye(3)[0], np.eye(3)[1], np.eye(3)[2], unit(np.array([1.0, 1.0, 0.0]))):
        R = Rotation.from_rotvec(np.pi * axis).as_matrix()
        np.testing.assert_allclose(so3.to_matrix(so3.from_matrix(R)), R, atol=1e-14)
        np.testing.assert_allclose(np.abs(so3.log_matrix(R)), np.pi * np.abs(axis), atol=1e-12)


def test_markley_average_against_scipy_and_sign_invariance():
    key = jax.random.PRNGKey(4)
    base = so3.exp(np.array([0.4, -0.2, 1.0]))
    noise = so3.exp(0.1 * jax.random.normal(key, (50, 3)))
    qs = so3.mul(base, noise)
    signs = np.where(np.arange(50) % 2 == 0, 1.0, -1.0)[:, None]
    mean = so3.average(qs * signs)
    ref = Rotation.from_quat(np.asarray(qs)[:, [1, 2, 3, 0]]).mean().as_quat()[[3, 0, 1, 2]]
    np.testing.assert_allclose(np.abs(np.dot(mean, ref)), 1.0, atol=1e-12)


def test_project_onto_so3():
    key = jax.random.PRNGKey(5)
    R = so3.random_matrix(key, (20,))
    M = R + 1e-3 * jax.random.normal(jax.random.PRNGKey(6), (20, 3, 3))
    P = so3.project(M)
    assert np.all(so3.is_rotation(P, 1e-12))
    # A reflection is mapped to a proper rotation, never returned as is.
    refl = np.diag([1.0, 1.0, -1.0]) @ np.asarray(R[0])
    assert bool(so3.is_rotation(so3.project(refl), 1e-12))
    # The projection of a rotation is itself.
    np.testing.assert_allclose(so3.project(R), R, atol=1e-12)


def test_left_jacobian_and_adjoint():
    w = np.array([0.7, -0.4, 1.1])
    d = 1e-6 * np.array([0.3, 0.2, -0.5])
    # Exp(w + d) ≈ Exp(J_l(w) d) Exp(w)
    lhs = so3.exp_matrix(w + d)
    rhs = so3.exp_matrix(so3.left_jacobian(w) @ d) @ so3.exp_matrix(w)
    np.testing.assert_allclose(lhs, rhs, atol=1e-11)
    np.testing.assert_allclose(
        so3.left_jacobian(w) @ so3.left_jacobian_inverse(w), np.eye(3), atol=1e-12
    )
    np.testing.assert_allclose(so3.right_jacobian(w), so3.left_jacobian(w).T, atol=1e-14)
    T = se3.exp(np.array([0.3, -1.2, 0.5, 1.0, 2.0, -3.0]))
    xi = np.array([0.1, 0.2, -0.3, 0.4, -0.5, 0.6])
    np.testing.assert_allclose(
        T @ se3.exp(xi) @ se3.inverse(T), se3.exp(se3.adjoint(T) @ xi), atol=1e-12
    )


def test_se3_helpers():
    key = jax.random.PRNGKey(7)
    T0, T1 = se3.random(key, (2,), translation_scale=2.0)
    q, t = se3.to_qt(T1)
    np.testing.assert_allclose(se3.from_qt(q, t), T1, atol=1e-14)
    np.testing.assert_allclose(se3.retract(T0, se3.local(T0, T1)), T1, atol=1e-12)
    ang, dist = se3.distance(T0, T1)
    R_rel = np.asarray(T0[:3, :3]).T @ np.asarray(T1[:3, :3])
    np.testing.assert_allclose(ang, Rotation.from_matrix(R_rel).magnitude(), atol=1e-12)
    np.testing.assert_allclose(dist, np.linalg.norm(np.asarray(T1[:3, 3] - T0[:3, 3])), atol=1e-14)
    Tb = se3.random(key, (3, 4), max_angle=0.5)
    assert Tb.shape == (3, 4, 4, 4)
    assert np.all(np.asarray(se3.distance(se3.identity(), Tb)[0]) <= 0.5 + 1e-12)
    p = np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(
        se3.apply(T1, p), (np.asarray(T1) @ np.append(p, 1.0))[:3], atol=1e-14
    )


def test_dualquat_screw_log_and_sclerp():
    T = se3.exp(np.array([0.3, -0.9, 0.4, 0.2, 0.5, -0.1]))
    dq = dualquat.from_se3(T)
    theta, d, l_axis, m = dualquat.screw(dq)
    # Rebuild from screw parameters: rotation theta about the axis l through p = l x m, slide d
    # along l.
    p = np.cross(l_axis, m)
    R = so3.exp_matrix(theta * l_axis)
    t = (np.eye(3) - R) @ p + d * l_axis
    np.testing.assert_allclose(se3.from_rt(R, t), T, atol=1e-12)
    np.testing.assert_allclose(dualquat.log(dq), se3.log(T), atol=1e-12)
    np.testing.assert_allclose(dualquat.to_se3(dualquat.exp(dualquat.log(dq))), T, atol=1e-12)
    # Pure translation: axis along t, zero angle.
    theta0, d0, l0, _ = dualquat.screw(dualquat.from_se3(se3.from_rt(np.eye(3), [0.0, 3.0, 4.0])))
    np.testing.assert_allclose([theta0, d0], [0.0, 5.0], atol=1e-12)
    np.testing.assert_allclose(l0, [0.0, 0.6, 0.8], atol=1e-12)
    a, b = dualquat.from_se3(se3.identity()), dq
    np.testing.assert_allclose(dualquat.to_se3(dualquat.sclerp(a, b, 0.0)), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(dualquat.to_se3(dualquat.sclerp(a, b, 1.0)), T, atol=1e-12)
    half = dualquat.to_se3(dualquat.sclerp(a, b, 0.5))
    np.testing.assert_allclose(half @ half, T, atol=1e-12)  # the midpoint is the square root
    n = dualquat.normalize(2.0 * dq + 1e-3 * np.arange(8))
    assert np.isclose(np.linalg.norm(n[:4]), 1.0) and abs(float(np.dot(n[:4], n[4:]))) < 1e-14


def test_batched_shapes():
    key = jax.random.PRNGKey(8)
    T = se3.random(key, (2, 3))
    assert se3.log(T).shape == (2, 3, 6)
    assert dualquat.from_se3(T).shape == (2, 3, 8)
    assert so3.from_matrix(T[..., :3, :3]).shape == (2, 3, 4)
    np.testing.assert_allclose(jax.vmap(jax.vmap(se3.log))(T), se3.log(T), atol=1e-15)


@pytest.mark.parametrize("ang", [1e-4, 1.0001e-4, 1e-3, 1.2e-3, 1e-2])
def test_se3_roundtrip_across_the_series_threshold(ang):
    # Found by hypothesis: at 1e-4 rad the closed form (1 - cos t)/t^2 cancelled to 1e-12 errors.
    axis = unit(np.array([1.0, -0.4, 0.3]))
    T = se3.from_rt(so3.exp_matrix(axis * ang), np.array([10.0, -7.0, 10.0]))
    np.testing.assert_allclose(se3_roundtrip(T), T, atol=1e-13)
    w = axis * ang
    np.testing.assert_allclose(so3_roundtrip(w), w, atol=1e-16)
