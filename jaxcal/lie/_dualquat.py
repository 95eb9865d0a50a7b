"""Unit dual quaternions as 8-vectors ``[q_r (w, x, y, z), q_d (w, x, y, z)]``, real part first.

``T = (R, t)`` maps to ``q_r = quat(R)`` (``w >= 0``) and ``q_d = 1/2 (0, t) ⊗ q_r``. The product of
dual quaternions equals the product of the poses they represent (Daniilidis 1999, eq. 6).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from . import _se3 as se3, _so3 as so3


def _split(dq: Array) -> tuple[Array, Array]:
    dq = jnp.asarray(dq)
    return dq[..., :4], dq[..., 4:]


def _pure(v: Array) -> Array:
    return jnp.concatenate([jnp.zeros_like(v[..., :1]), v], -1)


@jax.jit
def from_se3(T: Float[ArrayLike, "... 4 4"]) -> Float[Array, "... 8"]:
    """Pose to unit dual quaternion (real part with ``w >= 0``)."""
    q, t = se3.to_qt(T)
    return jnp.concatenate([q, 0.5 * so3.mul(_pure(t), q)], -1)


@jax.jit
def to_se3(dq: Float[ArrayLike, "... 8"]) -> Float[Array, "... 4 4"]:
    """Unit dual quaternion to pose: ``R = R(q_r)``, ``t = vec(2 q_d ⊗ q_r*)``."""
    qr, qd = _split(dq)
    t = 2.0 * so3.mul(qd, so3.conjugate(qr))[..., 1:]
    return se3.from_qt(qr, t)


@jax.jit
def from_qt(q: Float[ArrayLike, "... 4"], t: Float[ArrayLike, "... 3"]) -> Float[Array, "... 8"]:
    """Dual quaternion from rotation quaternion and translation."""
    q = jnp.asarray(q)
    t = jnp.asarray(t, q.dtype)
    return jnp.concatenate([q, 0.5 * so3.mul(_pure(t), q)], -1)


@jax.jit
def mul(a: Float[ArrayLike, "... 8"], b: Float[ArrayLike, "... 8"]) -> Float[Array, "... 8"]:
    """Dual-quaternion product ``(a_r + e a_d)(b_r + e b_d) = a_r b_r + e (a_r b_d + a_d b_r)``."""
    ar, ad = _split(a)
    br, bd = _split(b)
    return jnp.concatenate([so3.mul(ar, br), so3.mul(ar, bd) + so3.mul(ad, br)], -1)


@jax.jit
def conjugate(dq: Float[ArrayLike, "... 8"]) -> Float[Array, "... 8"]:
    """Quaternion conjugate of both parts, ``q_r* + e q_d*``: the inverse of a unit dual
    quaternion."""
    qr, qd = _split(dq)
    return jnp.concatenate([so3.conjugate(qr), so3.conjugate(qd)], -1)


@jax.jit
def dual_conjugate(dq: Float[ArrayLike, "... 8"]) -> Float[Array, "... 8"]:
    """Dual-number conjugate ``q_r - e q_d``."""
    qr, qd = _split(dq)
    return jnp.concatenate([qr, -qd], -1)


@jax.jit
def full_conjugate(dq: Float[ArrayLike, "... 8"]) -> Float[Array, "... 8"]:
    """Both conjugates combined, ``q_r* - e q_d*`` (used to transform points as dual
    quaternions)."""
    qr, qd = _split(dq)
    return jnp.concatenate([so3.conjugate(qr), -so3.conjugate(qd)], -1)


@jax.jit
def inverse(dq: Float[ArrayLike, "... 8"]) -> Float[Array, "... 8"]:
    """Inverse of a unit dual quaternion (its quaternion conjugate)."""
    return conjugate(dq)


@partial(jax.jit, static_argnames=("shape", "dtype"))
def identity(shape: tuple[int, ...] = (), dtype=jnp.float64) -> Float[Array, "... 8"]:
    return jnp.broadcast_to(jnp.array([1.0, 0, 0, 0, 0, 0, 0, 0], dtype=dtype), (*shape, 8))


@jax.jit
def normalize(dq: Float[ArrayLike, "... 8"]) -> Float[Array, "... 8"]:
    """Nearest unit dual quaternion: ``|q_r| = 1``, ``q_r . q_d = 0``, and ``w_r >= 0``."""
    qr, qd = _split(dq)
    n = jnp.linalg.norm(qr, axis=-1, keepdims=True)
    qr, qd = qr / n, qd / n
    qd = qd - jnp.sum(qr * qd, -1, keepdims=True) * qr
    sign = jnp.where(qr[..., :1] < 0.0, -1.0, 1.0)
    return jnp.concatenate([sign * qr, sign * qd], -1)


@jax.jit
def canonical(dq: Float[ArrayLike, "... 8"]) -> Float[Array, "... 8"]:
    """Representative with ``w_r >= 0`` of ``{dq, -dq}``."""
    dq = jnp.asarray(dq)
    return jnp.where(dq[..., :1] < 0.0, -dq, dq)


@jax.jit
def screw(dq: Float[ArrayLike, "... 8"]):
    """Screw parameters ``(theta, d, l, m)`` of a unit dual quaternion (Daniilidis 1999, eq. 7).

    ``theta`` rotation angle in ``[0, pi]``, ``d`` translation along the axis, ``l`` unit axis
    direction, ``m = p x l`` its moment (``p`` any point on the axis). For a pure translation
    (``theta = 0``) the axis is the translation direction and ``m = 0``.
    """
    dq = canonical(dq)
    qr, qd = _split(dq)
    v = qr[..., 1:]
    s_sq = jnp.sum(v * v, -1)
    pure = s_sq < 1e-20
    s = jnp.sqrt(jnp.where(pure, 1.0, s_sq))
    theta = 2.0 * jnp.arctan2(jnp.where(pure, 0.0, s), qr[..., 0])
    t = 2.0 * so3.mul(qd, so3.conjugate(qr))[..., 1:]
    t_norm = jnp.linalg.norm(t, axis=-1)
    t_safe = jnp.where(t_norm > 0, t_norm, 1.0)
    l_rot = v / s[..., None]
    l_pure = jnp.where((t_norm > 0)[..., None], t / t_safe[..., None], jnp.array([0.0, 0.0, 1.0]))
    l_axis = jnp.where(pure[..., None], l_pure, l_rot)
    d = jnp.sum(t * l_axis, -1)
    half = 0.5 * theta
    sin_half = jnp.where(pure, 1.0, jnp.sin(half))
    m = (qd[..., 1:] - 0.5 * d[..., None] * jnp.cos(half)[..., None] * l_axis) / sin_half[..., None]
    m = jnp.where(pure[..., None], 0.0, m)
    return theta, d, l_axis, m


@jax.jit
def log(dq: Float[ArrayLike, "... 8"]) -> Float[Array, "... 6"]:
    """Logarithm as the SE(3) twist ``[theta l, d l + theta m]`` (the same 6-vector as
    ``se3.log``)."""
    return se3.log(to_se3(dq))


@jax.jit
def exp(xi: Float[ArrayLike, "... 6"]) -> Float[Array, "... 8"]:
    """Exponential of an SE(3) twist ``[rotation, translation]`` as a unit dual quaternion."""
    return from_se3(se3.exp(xi))


@jax.jit
def power(dq: Float[ArrayLike, "... 8"], s: Float[ArrayLike, " ..."]) -> Float[Array, "... 8"]:
    """``dq^s`` along its screw (same axis, angle and pitch scaled by ``s``)."""
    s = jnp.asarray(s)
    return exp(s[..., None] * log(dq))


@jax.jit
def sclerp(
    a: Float[ArrayLike, "... 8"], b: Float[ArrayLike, "... 8"], s: Float[ArrayLike, " ..."]
) -> Float[Array, "... 8"]:
    """Screw linear interpolation ``a (a^* b)^s``: ``s = 0`` gives ``a``, ``s = 1`` gives ``b``."""
    return canonical(mul(a, power(mul(conjugate(a), b), s)))


@jax.jit
def transform_point(
    dq: Float[ArrayLike, "... 8"], p: Float[ArrayLike, "... 3"]
) -> Float[Array, "... 3"]:
    """Apply the rigid motion to points ``p``."""
    return se3.apply(to_se3(dq), p)
