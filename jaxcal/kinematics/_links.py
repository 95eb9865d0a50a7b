"""Link transforms of the Denavit-Hartenberg family and the screw exponential of POE models.

Every function is elementwise in plain ``jnp`` (no LAPACK), so it runs under
``jit``/``vmap``/``grad``. Angles in radians, lengths in the caller's unit.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..lie import _se3 as se3


def _rot(axis: int, angle: Array) -> Array:
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, one = jnp.zeros_like(angle), jnp.ones_like(angle)
    if axis == 0:
        rows = [[one, o, o], [o, c, -s], [o, s, c]]
    elif axis == 1:
        rows = [[c, o, s], [o, one, o], [-s, o, c]]
    else:
        rows = [[c, -s, o], [s, c, o], [o, o, one]]
    R = jnp.stack([jnp.stack(r, -1) for r in rows], -2)
    return se3.from_rt(R, jnp.zeros((*jnp.shape(angle), 3), R.dtype))


def _trans(axis: int, length: Array) -> Array:
    length = jnp.asarray(length)
    t = jnp.zeros((*length.shape, 3), length.dtype).at[..., axis].set(length)
    return se3.from_rt(jnp.broadcast_to(jnp.eye(3, dtype=length.dtype), (*length.shape, 3, 3)), t)


def rot_x(a: Array) -> Array:
    """``(..., 4, 4)`` rotation by ``a`` rad about x."""
    return _rot(0, jnp.asarray(a))


def rot_y(a: Array) -> Array:
    """``(..., 4, 4)`` rotation by ``a`` rad about y."""
    return _rot(1, jnp.asarray(a))


def rot_z(a: Array) -> Array:
    """``(..., 4, 4)`` rotation by ``a`` rad about z."""
    return _rot(2, jnp.asarray(a))


def trans_x(x: Array) -> Array:
    """``(..., 4, 4)`` translation by ``x`` along x."""
    return _trans(0, x)


def trans_z(z: Array) -> Array:
    """``(..., 4, 4)`` translation by ``z`` along z."""
    return _trans(2, z)


def standard_dh(
    theta: Array, d: Array, a: Array, alpha: Array, beta: Array
) -> Float[Array, "... 4 4"]:
    """Standard DH (Denavit & Hartenberg 1955) ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``, followed by
    Hayati's ``Ry(beta)`` (Hayati & Mirmirani 1985; ``beta = 0`` gives plain DH)."""
    return rot_z(theta) @ trans_z(d) @ trans_x(a) @ rot_x(alpha) @ rot_y(beta)


def modified_dh(
    theta: Array, d: Array, a: Array, alpha: Array, beta: Array
) -> Float[Array, "... 4 4"]:
    """Modified DH (Craig 1986) ``Rx(alpha_{i-1}) Ry(beta) Tx(a_{i-1}) Rz(theta_i) Tz(d_i)``; the
    Hayati-style ``Ry(beta)`` tilts a nearly parallel axis (``beta = 0`` gives plain Craig DH)."""
    return rot_x(alpha) @ rot_y(beta) @ trans_x(a) @ rot_z(theta) @ trans_z(d)


def screw_exp(xi: Float[Array, "... 6"], q: Array) -> Float[Array, "... 4 4"]:
    """``exp(xi q)`` of a joint screw ``xi = [omega, v]`` (rotation first: docs/conventions.md)."""
    return se3.exp(jnp.asarray(xi) * jnp.asarray(q)[..., None])


def standard_dh_closed(theta: Array, d: Array, a: Array, alpha: Array) -> Float[Array, "... 4 4"]:
    """``Rz(theta) Tz(d) Tx(a) Rx(alpha)`` written out entry by entry (one op set for every
    link)."""
    ct, st, ca, sa = jnp.cos(theta), jnp.sin(theta), jnp.cos(alpha), jnp.sin(alpha)
    o, one = jnp.zeros_like(ct), jnp.ones_like(ct)
    return jnp.stack(
        [
            jnp.stack([ct, -st * ca, st * sa, a * ct], -1),
            jnp.stack([st, ct * ca, -ct * sa, a * st], -1),
            jnp.stack([o, sa, ca, d], -1),
            jnp.stack([o, o, o, one], -1),
        ],
        -2,
    )


def modified_dh_closed(theta: Array, d: Array, a: Array, alpha: Array) -> Float[Array, "... 4 4"]:
    """``Rx(alpha) Tx(a) Rz(theta) Tz(d)`` (Craig) written out entry by entry."""
    ct, st, ca, sa = jnp.cos(theta), jnp.sin(theta), jnp.cos(alpha), jnp.sin(alpha)
    o, one = jnp.zeros_like(ct), jnp.ones_like(ct)
    return jnp.stack(
        [
            jnp.stack([ct, -st, o, a], -1),
            jnp.stack([st * ca, ct * ca, -sa, -sa * d], -1),
            jnp.stack([st * sa, ct * sa, ca, ca * d], -1),
            jnp.stack([o, o, o, one], -1),
        ],
        -2,
    )
