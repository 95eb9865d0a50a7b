"""Input validation at the Python boundary, shared by every solver.

Checks run only on concrete values: inside ``jax.jit``/``vmap``/``grad`` the inputs are tracers, the
checks are skipped, and solvers report problems through their ``status`` codes instead.
"""

from __future__ import annotations

import jax
import numpy as np


def is_traced(*values) -> bool:
    """True when any leaf of ``values`` is a JAX tracer (we are inside a transformation)."""
    leaves = jax.tree_util.tree_leaves(values)
    return any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)


def as_numpy(name: str, value) -> np.ndarray:
    """Concrete float array, or a clear ``ValueError`` for non-numeric input."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a numeric array, got {type(value).__name__} ({exc})") from None
    return arr


def check_finite(name: str, value) -> None:
    """Raise when the array holds NaN or infinity, naming the first bad index."""
    if is_traced(value):
        return
    arr = as_numpy(name, value)
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name}: contains NaN or infinity (first at index {idx})")


def check_trailing_shape(name: str, value, trailing: tuple[int, ...], min_leading: int = 0) -> None:
    """Raise unless ``value.shape`` ends in ``trailing`` (``-1`` matches any size)."""
    shape = np.shape(value)
    k = len(trailing)
    ok = len(shape) >= k + min_leading and all(
        want == -1 or got == want for got, want in zip(shape[len(shape) - k :], trailing)
    )
    if not ok:
        pretty = ", ".join("N" if t == -1 else str(t) for t in trailing)
        lead = "..., " * (min_leading > 0) + ("N, " * min_leading)
        raise ValueError(f"{name}: expected shape ({lead}{pretty}), got {tuple(shape)}")


def check_poses(name: str, T, min_count: int | None = None, tol: float = 1e-6) -> None:
    """Raise unless ``T`` is an array of rigid transforms ``(..., 4, 4)``: finite, rotation block
    orthonormal with det +1, bottom row ``[0, 0, 0, 1]``; at least ``min_count`` of them along the
    second-to-last batch axis when given."""
    check_trailing_shape(name, T, (4, 4), min_leading=0 if min_count is None else 1)
    if is_traced(T):
        return
    check_finite(name, T)
    arr = as_numpy(name, T)
    if min_count is not None and arr.shape[-3] < min_count:
        raise ValueError(f"{name}: need at least {min_count} poses, got {arr.shape[-3]}")
    R = arr[..., :3, :3]
    orth = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
    det = np.linalg.det(R)
    bottom = np.abs(arr[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
    bad = (orth > tol) | (np.abs(det - 1.0) > tol) | (bottom > tol)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        why = (
            "bottom row is not [0, 0, 0, 1]"
            if bottom[idx] > tol
            else f"rotation block is not orthonormal with det +1 (|R^T R - I| = {orth[idx]:.2e}, det = {det[idx]:.6f})"
        )
        raise ValueError(f"{name}[{', '.join(map(str, idx))}]: not a rigid transform: {why}")


def check_points(name: str, P, min_count: int = 1) -> None:
    """Raise unless ``P`` is ``(..., N, 3)``, finite, with ``N >= min_count``."""
    check_trailing_shape(name, P, (-1, 3))
    if is_traced(P):
        return
    check_finite(name, P)
    n = np.shape(P)[-2]
    if n < min_count:
        raise ValueError(f"{name}: need at least {min_count} points, got {n}")
