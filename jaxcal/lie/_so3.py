"""SO(3): unit quaternions ``(w, x, y, z)`` and rotation matrices.

All functions broadcast over leading dimensions. Series expansions guard every ``0/0`` with the
"double where" trick so values *and* gradients are finite at zero rotation and near pi.
Quaternions returned by this module have ``w >= 0`` (``q`` and ``-q`` are the same rotation).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .. import _linalg

# Below this squared angle the Taylor series replace the closed forms; their first omitted terms are
# O(theta^6) ~ 1e-18 here, while the closed forms still lose digits to cancellation just above it.
_SMALL_SQ = 1e-6


def _safe_sq_norm(v: Array) -> tuple[Array, Array, Array]:
    """Return ``(theta_sq, theta, small)`` with ``theta`` differentiable at 0 (double where)."""
    theta_sq = jnp.sum(v * v, axis=-1)
    small = theta_sq < _SMALL_SQ
    theta = jnp.sqrt(jnp.where(small, 1.0, theta_sq))
    return theta_sq, theta, small


@jax.jit
def hat(omega: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3 3"]:
    """Skew matrix ``[omega]x`` with ``[omega]x v = omega x v``."""
    omega = jnp.asarray(omega)
    x, y, z = omega[..., 0], omega[..., 1], omega[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2
    )


@jax.jit
def vee(S: Float[ArrayLike, "... 3 3"]) -> Float[Array, "... 3"]:
    """Inverse of :func:`hat` (antisymmetric part of ``S``)."""
    S = jnp.asarray(S)
    return 0.5 * jnp.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]], -1
    )


# --------------------------------------------------------------------------------------------
# Quaternion algebra
# --------------------------------------------------------------------------------------------


@jax.jit
def mul(q1: Float[ArrayLike, "... 4"], q2: Float[ArrayLike, "... 4"]) -> Float[Array, "... 4"]:
    """Hamilton product ``q1 ⊗ q2`` (rotation ``q2`` first, then ``q1``). No sign
    canonicalisation."""
    q1, q2 = jnp.asarray(q1), jnp.asarray(q2)
    w1, x1, y1, z1 = q1[..., 0], q1[..., 1], q1[..., 2], q1[..., 3]
    w2, x2, y2, z2 = q2[..., 0], q2[..., 1], q2[..., 2], q2[..., 3]
    return jnp.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        -1,
    )


@jax.jit
def conjugate(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 4"]:
    """Quaternion conjugate ``(w, -x, -y, -z)``."""
    q = jnp.asarray(q)
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


@jax.jit
def inverse(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 4"]:
    """Inverse of a unit quaternion (its conjugate)."""
    return conjugate(q)


@jax.jit
def canonical(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 4"]:
    """Pick the representative with ``w >= 0`` of ``{q, -q}``; at exactly ``w = 0`` (180 degrees)
    the first non-zero of ``x, y, z`` is made positive, so the choice is deterministic."""
    q = jnp.asarray(q)
    # Sign of the first non-zero component, scanning w, x, y, z.
    sign = jnp.ones(q.shape[:-1], q.dtype)
    decided = jnp.zeros(q.shape[:-1], bool)
    for k in range(4):
        c = q[..., k]
        sign = jnp.where(~decided & (c < 0.0), -1.0, sign)
        decided = decided | (c != 0.0)
    return q * sign[..., None]


@jax.jit
def normalize(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 4"]:
    """Scale to unit norm and canonicalise to ``w >= 0``."""
    q = jnp.asarray(q)
    return canonical(q / jnp.linalg.norm(q, axis=-1, keepdims=True))


@partial(jax.jit, static_argnames=("shape", "dtype"))
def identity(shape: tuple[int, ...] = (), dtype=jnp.float64) -> Float[Array, "... 4"]:
    """Identity quaternion(s) ``(1, 0, 0, 0)`` with batch ``shape``."""
    return jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0, 0.0], dtype=dtype), (*shape, 4))


@jax.jit
def rotate(q: Float[ArrayLike, "... 4"], v: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3"]:
    """Rotate vectors ``v`` by unit quaternion ``q`` (``R(q) @ v``)."""
    q, v = jnp.asarray(q), jnp.asarray(v)
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


# --------------------------------------------------------------------------------------------
# Exponential and logarithm (rotation vector <-> quaternion / matrix)
# --------------------------------------------------------------------------------------------


@jax.jit
def exp(omega: Float[ArrayLike, "... 3"]) -> Float[Array, "... 4"]:
    """Rotation vector (axis * angle, rad) to unit quaternion. Returned as computed (``w >= 0`` for
    angles up to pi; larger angles give ``w < 0``, the same rotation)."""
    omega = jnp.asarray(omega)
    theta_sq, theta, small = _safe_sq_norm(omega)
    half = 0.5 * theta
    # sin(theta/2)/theta and cos(theta/2) with their Taylor series near zero.
    s = jnp.where(small, 0.5 - theta_sq / 48.0 + theta_sq**2 / 3840.0, jnp.sin(half) / theta)
    c = jnp.where(small, 1.0 - theta_sq / 8.0 + theta_sq**2 / 384.0, jnp.cos(half))
    return jnp.concatenate([c[..., None], s[..., None] * omega], -1)


@jax.jit
def log(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 3"]:
    """Unit quaternion to rotation vector with angle in ``[0, pi]`` (either sign of ``q``)."""
    q = canonical(q)
    w, v = q[..., 0], q[..., 1:]
    n_sq, n, small = _safe_sq_norm(v)
    # 2*atan2(n, w)/n; near n = 0 (w ~ 1) the series of 2*atan(x)/x with x = n/w.
    w_safe = jnp.where(small, w, 1.0)
    x_sq = n_sq / jnp.where(small, w_safe * w_safe, 1.0)
    series = (2.0 / w_safe) * (1.0 - x_sq / 3.0 + x_sq**2 / 5.0)
    k = jnp.where(small, series, 2.0 * jnp.arctan2(n, w) / n)
    return k[..., None] * v


@jax.jit
def angle(q: Float[ArrayLike, "... 4"]) -> Float[Array, " ..."]:
    """Rotation angle in ``[0, pi]`` of a unit quaternion (stable at 0 and pi)."""
    q = canonical(q)
    n = jnp.linalg.norm(q[..., 1:], axis=-1)
    return 2.0 * jnp.arctan2(n, q[..., 0])


def _exp_coefficients(theta_sq: Array, theta: Array, small: Array) -> tuple[Array, Array, Array]:
    """``A = sin t / t``, ``B = (1 - cos t)/t^2``, ``C = (t - sin t)/t^3`` with series at 0."""
    t2 = theta_sq
    a = jnp.where(small, 1.0 - t2 / 6.0 + t2**2 / 120.0, jnp.sin(theta) / theta)
    # 1 - cos t = 2 sin^2(t/2): no cancellation for small t (it multiplies the first-order term).
    b = jnp.where(small, 0.5 - t2 / 24.0 + t2**2 / 720.0, 2.0 * (jnp.sin(0.5 * theta) / theta) ** 2)
    c = jnp.where(
        small, 1.0 / 6.0 - t2 / 120.0 + t2**2 / 5040.0, (theta - jnp.sin(theta)) / theta**3
    )
    return a, b, c


@jax.jit
def exp_matrix(omega: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3 3"]:
    """Rotation vector to rotation matrix (Rodrigues), ``R = I + A[w]x + B[w]x^2``."""
    omega = jnp.asarray(omega)
    theta_sq, theta, small = _safe_sq_norm(omega)
    a, b, _ = _exp_coefficients(theta_sq, theta, small)
    K = hat(omega)
    eye = jnp.eye(3, dtype=omega.dtype)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


@jax.jit
def log_matrix(R: Float[ArrayLike, "... 3 3"]) -> Float[Array, "... 3"]:
    """Rotation matrix to rotation vector, through the quaternion (well conditioned at 0 and pi)."""
    return log(from_matrix(R))


@jax.jit
def left_jacobian(omega: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3 3"]:
    """Left Jacobian ``J_l = I + B[w]x + C[w]x^2`` of SO(3) (also the SE(3) ``V`` matrix)."""
    omega = jnp.asarray(omega)
    theta_sq, theta, small = _safe_sq_norm(omega)
    _, b, c = _exp_coefficients(theta_sq, theta, small)
    K = hat(omega)
    eye = jnp.eye(3, dtype=omega.dtype)
    return eye + b[..., None, None] * K + c[..., None, None] * (K @ K)


@jax.jit
def left_jacobian_inverse(omega: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3 3"]:
    """``J_l^{-1} = I - [w]x/2 + D[w]x^2``, ``D = (1 - t sin t / (2(1 - cos t)))/t^2`` (|w| < 2
    pi)."""
    omega = jnp.asarray(omega)
    theta_sq, theta, small = _safe_sq_norm(omega)
    t2 = theta_sq
    half = 0.5 * theta
    # t sin t / (2(1-cos t)) = (t/2) cot(t/2).
    d = jnp.where(
        small,
        1.0 / 12.0 + t2 / 720.0 + t2**2 / 30240.0,
        (1.0 - half * jnp.cos(half) / jnp.sin(half)) / theta**2,
    )
    K = hat(omega)
    eye = jnp.eye(3, dtype=omega.dtype)
    return eye - 0.5 * K + d[..., None, None] * (K @ K)


@jax.jit
def right_jacobian(omega: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3 3"]:
    """Right Jacobian ``J_r(w) = J_l(-w)``: ``Exp(w + d) ~ Exp(w) Exp(J_r d)``."""
    return left_jacobian(-jnp.asarray(omega))


@jax.jit
def right_jacobian_inverse(omega: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3 3"]:
    """Inverse of :func:`right_jacobian`."""
    return left_jacobian_inverse(-jnp.asarray(omega))


# --------------------------------------------------------------------------------------------
# Matrix conversions
# --------------------------------------------------------------------------------------------


@jax.jit
def to_matrix(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 3 3"]:
    """Unit quaternion to rotation matrix, ``R = I + 2w[v]x + 2[v]x^2``."""
    q = jnp.asarray(q)
    w, v = q[..., 0], q[..., 1:]
    K = hat(v)
    eye = jnp.eye(3, dtype=q.dtype)
    return eye + 2.0 * w[..., None, None] * K + 2.0 * (K @ K)


@jax.jit
def from_matrix(R: Float[ArrayLike, "... 3 3"]) -> Float[Array, "... 4"]:
    """Rotation matrix to unit quaternion (``w >= 0``), robust for every angle including pi.

    Shepperd's method: of the four algebraically equivalent extractions, use the one with the
    largest pivot (computed for all four so the function stays branch-free under jit and vmap).
    """
    R = jnp.asarray(R)
    r00, r11, r22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    r01, r02, r10 = R[..., 0, 1], R[..., 0, 2], R[..., 1, 0]
    r12, r20, r21 = R[..., 1, 2], R[..., 2, 0], R[..., 2, 1]
    # 4*q_k^2 for each candidate pivot k in (w, x, y, z).
    pivots = jnp.stack(
        [
            1.0 + r00 + r11 + r22,
            1.0 + r00 - r11 - r22,
            1.0 - r00 + r11 - r22,
            1.0 - r00 - r11 + r22,
        ],
        -1,
    )
    cand = jnp.stack(
        [
            jnp.stack([pivots[..., 0], r21 - r12, r02 - r20, r10 - r01], -1),
            jnp.stack([r21 - r12, pivots[..., 1], r01 + r10, r02 + r20], -1),
            jnp.stack([r02 - r20, r01 + r10, pivots[..., 2], r12 + r21], -1),
            jnp.stack([r10 - r01, r02 + r20, r12 + r21, pivots[..., 3]], -1),
        ],
        -2,
    )
    best = jnp.argmax(pivots, axis=-1)
    p = jnp.take_along_axis(pivots, best[..., None], -1)
    idx = jnp.broadcast_to(best[..., None, None], (*best.shape, 1, 4))
    q = jnp.take_along_axis(cand, idx, -2)[..., 0, :]
    # Largest pivot is >= 1 for a rotation, so the sqrt is never taken at 0.
    q = q * (0.5 / jnp.sqrt(jnp.maximum(p, 1e-300)))
    return normalize(q)


@jax.jit
def from_rotvec(omega: Float[ArrayLike, "... 3"]) -> Float[Array, "... 4"]:
    """Rotation vector to canonical quaternion (``w >= 0``)."""
    return canonical(exp(omega))


@jax.jit
def to_rotvec(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 3"]:
    """Quaternion to rotation vector (alias of :func:`log`)."""
    return log(q)


@jax.jit
def project(M: Float[ArrayLike, "... 3 3"]) -> Float[Array, "... 3 3"]:
    """Nearest rotation in the Frobenius norm: ``U diag(1, 1, det(U V^T)) V^T`` (never a
    reflection)."""
    # Horn's quaternion eigenproblem in plain jnp (no batched LAPACK: see jaxcal._linalg).
    return jnp.vectorize(_linalg.nearest_rotation, signature="(3,3)->(3,3)")(jnp.asarray(M))


@jax.jit
def average(
    q: Float[ArrayLike, "... n 4"], weights: Float[ArrayLike, "... n"] | None = None
) -> Float[Array, "... 4"]:
    """Markley et al. (2007) quaternion mean: principal eigenvector of ``sum w_i q_i q_i^T``.

    Insensitive to the sign of each input quaternion.
    """
    q = jnp.asarray(q)
    w = jnp.ones(q.shape[:-1], q.dtype) if weights is None else jnp.asarray(weights, q.dtype)
    M = jnp.einsum("...n,...ni,...nj->...ij", w, q, q)
    _, vecs = jnp.vectorize(_linalg.eigh, signature="(4,4)->(4),(4,4)")(M)
    return canonical(vecs[..., :, -1])


@partial(jax.jit, static_argnames=("shape", "dtype"))
def random(key: jax.Array, shape: tuple[int, ...] = (), dtype=jnp.float64) -> Float[Array, "... 4"]:
    """Uniformly distributed random unit quaternions (``w >= 0``) of batch ``shape``."""
    g = jax.random.normal(key, (*shape, 4), dtype=dtype)
    return normalize(g)


@partial(jax.jit, static_argnames=("shape", "dtype"))
def random_matrix(
    key: jax.Array, shape: tuple[int, ...] = (), dtype=jnp.float64
) -> Float[Array, "... 3 3"]:
    """Uniformly distributed random rotation matrices of batch ``shape``."""
    return to_matrix(random(key, shape, dtype))


@jax.jit
def is_rotation(R, tol: float = 1e-6):
    """Boolean array: ``R`` is orthonormal with determinant +1 within ``tol``."""
    R = jnp.asarray(R)
    eye = jnp.eye(3, dtype=R.dtype)
    err = jnp.max(jnp.abs(jnp.swapaxes(R, -1, -2) @ R - eye), axis=(-2, -1))
    return (err < tol) & (jnp.abs(_linalg.det3(R) - 1.0) < tol)
