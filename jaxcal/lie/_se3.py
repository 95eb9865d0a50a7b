"""SE(3) on ``(..., 4, 4)`` homogeneous matrices with 6-vector tangents ``[rotation, translation]``.

``T_a_b`` maps frame-b coordinates to frame a; ``compose(T_a_b, T_b_c) = T_a_c``. Perturbations are
on the right, ``T ⊕ delta = T @ exp(delta)``. Lengths are in the caller's unit; angles in radians.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from . import _so3 as so3


@jax.jit
def from_rt(
    R: Float[ArrayLike, "... 3 3"], t: Float[ArrayLike, "... 3"]
) -> Float[Array, "... 4 4"]:
    """Pose from rotation matrix and translation."""
    R, t = jnp.asarray(R), jnp.asarray(t)
    batch = jnp.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    R = jnp.broadcast_to(R, (*batch, 3, 3))
    t = jnp.broadcast_to(t, (*batch, 3))
    top = jnp.concatenate([R, t[..., None]], -1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], dtype=top.dtype), (*batch, 1, 4))
    return jnp.concatenate([top, bottom], -2)


@jax.jit
def to_rt(T: Float[ArrayLike, "... 4 4"]) -> tuple[Float[Array, "... 3 3"], Float[Array, "... 3"]]:
    """Split a pose into ``(R, t)``."""
    T = jnp.asarray(T)
    return T[..., :3, :3], T[..., :3, 3]


@jax.jit
def from_qt(q: Float[ArrayLike, "... 4"], t: Float[ArrayLike, "... 3"]) -> Float[Array, "... 4 4"]:
    """Pose from quaternion ``(w, x, y, z)`` and translation."""
    return from_rt(so3.to_matrix(q), t)


@jax.jit
def to_qt(T: Float[ArrayLike, "... 4 4"]) -> tuple[Float[Array, "... 4"], Float[Array, "... 3"]]:
    """Split a pose into ``(quaternion (w >= 0), translation)``."""
    R, t = to_rt(T)
    return so3.from_matrix(R), t


@partial(jax.jit, static_argnames=("shape", "dtype"))
def identity(shape: tuple[int, ...] = (), dtype=jnp.float64) -> Float[Array, "... 4 4"]:
    """Identity pose(s) with batch ``shape``."""
    return jnp.broadcast_to(jnp.eye(4, dtype=dtype), (*shape, 4, 4))


@jax.jit
def compose(
    T_a_b: Float[ArrayLike, "... 4 4"], T_b_c: Float[ArrayLike, "... 4 4"]
) -> Float[Array, "... 4 4"]:
    """``T_a_c = T_a_b @ T_b_c``."""
    return jnp.asarray(T_a_b) @ jnp.asarray(T_b_c)


@jax.jit
def inverse(T: Float[ArrayLike, "... 4 4"]) -> Float[Array, "... 4 4"]:
    """Closed-form inverse ``[R^T, -R^T t]`` (exact, unlike a general matrix inverse)."""
    R, t = to_rt(T)
    Rt = jnp.swapaxes(R, -1, -2)
    return from_rt(Rt, -jnp.einsum("...ij,...j->...i", Rt, t))


@jax.jit
def apply(T: Float[ArrayLike, "... 4 4"], p: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3"]:
    """Transform points: ``R p + t`` (broadcast over leading dimensions)."""
    R, t = to_rt(T)
    return jnp.einsum("...ij,...j->...i", R, jnp.asarray(p)) + t


@jax.jit
def exp(xi: Float[ArrayLike, "... 6"]) -> Float[Array, "... 4 4"]:
    """Tangent ``[phi, rho]`` to pose ``[Exp(phi), J_l(phi) rho]``."""
    xi = jnp.asarray(xi)
    phi, rho = xi[..., :3], xi[..., 3:]
    R = so3.exp_matrix(phi)
    t = jnp.einsum("...ij,...j->...i", so3.left_jacobian(phi), rho)
    return from_rt(R, t)


@jax.jit
def log(T: Float[ArrayLike, "... 4 4"]) -> Float[Array, "... 6"]:
    """Pose to tangent ``[phi, J_l(phi)^{-1} t]``, rotation angle in ``[0, pi]``."""
    R, t = to_rt(T)
    phi = so3.log_matrix(R)
    rho = jnp.einsum("...ij,...j->...i", so3.left_jacobian_inverse(phi), t)
    return jnp.concatenate([phi, rho], -1)


@jax.jit
def adjoint(T: Float[ArrayLike, "... 4 4"]) -> Float[Array, "... 6 6"]:
    """Adjoint for the ``[rotation, translation]`` ordering: ``T exp(d) = exp(Ad_T d) T``.

    ``Ad_T = [[R, 0], [[t]x R, R]]``.
    """
    R, t = to_rt(T)
    zero = jnp.zeros_like(R)
    top = jnp.concatenate([R, zero], -1)
    bottom = jnp.concatenate([so3.hat(t) @ R, R], -1)
    return jnp.concatenate([top, bottom], -2)


@jax.jit
def retract(
    T: Float[ArrayLike, "... 4 4"], delta: Float[ArrayLike, "... 6"]
) -> Float[Array, "... 4 4"]:
    """Right perturbation ``T ⊕ delta = T @ exp(delta)``."""
    return jnp.asarray(T) @ exp(delta)


@jax.jit
def local(
    T0: Float[ArrayLike, "... 4 4"], T1: Float[ArrayLike, "... 4 4"]
) -> Float[Array, "... 6"]:
    """Right difference ``T1 ⊖ T0 = log(T0^{-1} T1)`` (inverse of :func:`retract`)."""
    return log(inverse(T0) @ jnp.asarray(T1))


@jax.jit
def distance(
    T0: Float[ArrayLike, "... 4 4"], T1: Float[ArrayLike, "... 4 4"]
) -> tuple[Float[Array, " ..."], Float[Array, " ..."]]:
    """Rotation angle (rad) of ``R0^T R1`` and Euclidean distance ``|t1 - t0|`` between poses."""
    R0, t0 = to_rt(T0)
    R1, t1 = to_rt(T1)
    ang = so3.angle(so3.from_matrix(jnp.swapaxes(R0, -1, -2) @ R1))
    return ang, jnp.linalg.norm(t1 - t0, axis=-1)


@partial(jax.jit, static_argnames=("shape", "max_angle", "dtype"))
def random(
    key: jax.Array,
    shape: tuple[int, ...] = (),
    translation_scale: float = 1.0,
    max_angle: float | None = None,
    dtype=jnp.float64,
) -> Float[Array, "... 4 4"]:
    """Random poses: rotation uniform on SO(3) (or with angle uniform in ``[0, max_angle]`` about a
    uniform axis), translation uniform in the cube ``[-translation_scale, translation_scale]^3``."""
    k_rot, k_ang, k_t = jax.random.split(key, 3)
    if max_angle is None:
        R = so3.random_matrix(k_rot, shape, dtype)
    else:
        axis = jax.random.normal(k_rot, (*shape, 3), dtype)
        axis = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
        ang = jax.random.uniform(k_ang, shape, dtype, 0.0, max_angle)
        R = so3.exp_matrix(axis * ang[..., None])
    t = jax.random.uniform(k_t, (*shape, 3), dtype, -translation_scale, translation_scale)
    return from_rt(R, t)


@jax.jit
def is_pose(T, tol: float = 1e-6):
    """Boolean array: ``T`` is a valid rigid transform (rotation block orthonormal, bottom row
    ``[0, 0, 0, 1]``) within ``tol``."""
    T = jnp.asarray(T)
    bottom = jnp.max(jnp.abs(T[..., 3, :] - jnp.array([0.0, 0.0, 0.0, 1.0], T.dtype)), axis=-1)
    return so3.is_rotation(T[..., :3, :3], tol) & (bottom < tol)
