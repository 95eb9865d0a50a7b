"""Pose <-> 6-vector features for the learned motion map: ``[rotation vector (3, rad), translation
(3)]``.

The rotation vector (not Euler angles) keeps the map smooth and isotropic; the translation is the
plain translation column (not the SE(3) log's ``J^-1 t``), so translation errors of a prediction are
Euclidean errors in the data's length unit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .._checks import check_finite, check_trailing_shape
from ..lie import se3, so3

__all__ = ["pose_to_vector", "vector_to_pose"]


@jax.jit
def _pose_to_vector(T):
    R, t = se3.to_rt(T)
    return jnp.concatenate([so3.log_matrix(R), t], axis=-1)


def pose_to_vector(T: Float[ArrayLike, "... 4 4"]) -> Float[Array, "... 6"]:
    """``(..., 4, 4)`` poses to ``(..., 6)`` vectors ``[rotvec (rad), t]``.

    Raises:
        ValueError: for a shape other than ``(..., 4, 4)`` or NaN/infinity (concrete input only).
    """
    check_trailing_shape("pose_to_vector: T", T, (4, 4))
    check_finite("pose_to_vector: T", T)  # skipped for tracers
    return _pose_to_vector(jnp.asarray(T))


@jax.jit
def vector_to_pose(v: Float[ArrayLike, "... 6"]) -> Float[Array, "... 4 4"]:
    """Inverse of :func:`pose_to_vector`."""
    v = jnp.asarray(v)
    return se3.from_rt(so3.exp_matrix(v[..., :3]), v[..., 3:])
