"""Unknowns as pytrees of SE(3) poses and Euclidean arrays, updated through tangent increments."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..lie import _se3 as se3


class Pose(eqx.Module):
    """Marks an SE(3) unknown ``T`` (4x4) inside the pytree given to :func:`least_squares`.

    It is updated on the right, ``T @ exp(delta)`` with ``delta = [rotation (rad), translation]``,
    so its 6 tangent coordinates are expressed in the pose's own frame.
    """

    T: Float[Array, "4 4"]


def _is_pose(node) -> bool:
    return isinstance(node, Pose)


def leaves(x) -> list:
    """Unknown leaves in order: :class:`Pose` objects and Euclidean arrays."""
    return jax.tree_util.tree_leaves(x, is_leaf=_is_pose)


def leaf_dims(x) -> list[int]:
    """Tangent dimension of each unknown leaf (6 for a pose, size for an array)."""
    return [6 if _is_pose(leaf) else int(jnp.size(leaf)) for leaf in leaves(x)]


def leaf_names(x) -> list[str]:
    """Readable names of the unknown leaves from their pytree paths (``X``, ``Y``,
    ``radius``...)."""
    paths = jax.tree_util.tree_flatten_with_path(x, is_leaf=_is_pose)[0]
    names = []
    for path, _ in paths:
        parts = []
        for key in path:
            if isinstance(key, jax.tree_util.DictKey):
                parts.append(str(key.key))
            elif isinstance(key, jax.tree_util.SequenceKey):
                parts.append(str(key.idx))
            elif isinstance(key, jax.tree_util.GetAttrKey):
                if key.name != "T":
                    parts.append(key.name)
            else:
                parts.append(str(key))
        names.append(".".join(parts) or "x")
    return names


def retract(x, delta: Float[Array, " p"]):
    """Apply the flat tangent increment ``delta`` to every unknown of ``x``."""
    flat, treedef = jax.tree_util.tree_flatten(x, is_leaf=_is_pose)
    out, offset = [], 0
    for leaf in flat:
        if _is_pose(leaf):
            out.append(Pose(se3.retract(leaf.T, delta[offset : offset + 6])))
            offset += 6
        else:
            leaf = jnp.asarray(leaf)
            n = leaf.size
            out.append(leaf + delta[offset : offset + n].reshape(leaf.shape).astype(leaf.dtype))
            offset += n
    return jax.tree_util.tree_unflatten(treedef, out)


def unwrap(x):
    """Replace every :class:`Pose` by its 4x4 matrix."""
    return jax.tree_util.tree_map(
        lambda leaf: leaf.T if _is_pose(leaf) else leaf, x, is_leaf=_is_pose
    )
