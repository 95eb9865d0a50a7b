"""Lie-group core: pure array functions on SO(3) (quaternions, matrices), SE(3) and dual
quaternions.

Conventions (docs/conventions.md): quaternions ``(w, x, y, z)``, unit, returned with ``w >= 0``;
poses are ``(..., 4, 4)`` matrices ``T_a_b``; SE(3) tangents are ``[rotation (3), translation (3)]``
with right perturbation ``T @ exp(delta)``; dual quaternions are 8-vectors, real part first.
Every function broadcasts over leading batch dimensions and is safe under jit, vmap and grad.

The public functions are ``jax.jit``-wrapped (shapes, dtypes and ``max_angle`` static): called
eagerly, one is one compiled program per argument shape instead of one per jnp operation inside it
(``se3.to_qt`` was 22 of them); inside a caller's jit it is traced once per shape and inlined.
"""

from . import _dualquat as dualquat, _se3 as se3, _so3 as so3

__all__ = ["so3", "se3", "dualquat"]
