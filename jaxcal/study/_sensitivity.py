"""Sensitivity of calibrated transforms to their inputs, by differentiating through the solver
(implicit function theorem: optimistix ImplicitAdjoint, or the hand-eye fast path's custom_jvp)."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..lie import _se3 as se3


def _tangent_fn(solve: Callable, params, attr):
    pick = attr if callable(attr) else (lambda result: getattr(result, attr))
    X_ref = jax.lax.stop_gradient(pick(solve(params)))

    def f(p):
        # Right-tangent coordinates of X(p) at X(params): [rotation (rad), translation].
        return se3.local(X_ref, pick(solve(p)))

    return f


def sensitivity(solve: Callable, params, *, attr="X", mode: str = "rev"):
    """Jacobian of the calibrated transform's tangent ``[rot (rad), trans]`` (6,) w.r.t. ``params``.

    Args:
        solve: ``params -> result`` with ``result.<attr>`` a 4x4 pose (e.g. ``lambda B:
        jc.solve_axxb(A, B)``;
            ``params`` may be the data, or noise / design parameters that generate it).
        params: pytree of arrays.
        attr: which transform of the result (``"X"``, ``"Y"``, ``"Z"``), or ``result -> (4, 4)``.
        mode: ``"rev"`` (``jax.jacrev``, best for large inputs) or ``"fwd"`` (``jax.jacfwd``).

    Returns:
        A pytree like ``params`` whose leaves have shape ``(6, *leaf.shape)``.

    The derivative is exact (implicit function theorem through every solve, estimated noise
    included) except where the solver made a discrete choice: RANSAC's inlier set, measurements
    screened out, robust (IRLS) weights are held fixed. A warning says so when the result reports
    rejected measurements.
    """
    _warn_if_discrete(solve, params)
    f = _tangent_fn(solve, params, attr)
    if mode == "rev":
        return jax.jacrev(f)(params)
    if mode == "fwd":
        return jax.jacfwd(f)(params)
    raise ValueError(f"mode must be 'rev' or 'fwd', got {mode!r}")


def _warn_if_discrete(solve: Callable, params) -> None:
    import warnings

    from .. import _checks

    if _checks.is_traced(params):
        return
    result = solve(params)
    rejected = getattr(result, "num_rejected", None)
    if rejected is not None and np.any(np.asarray(rejected) > 0):
        warnings.warn(
            f"sensitivity: the solve rejected {int(np.max(np.asarray(rejected)))} measurement(s) "
            "(RANSAC, robust loss or motion screening); the gradient holds that discrete "
            "choice fixed "
            "and is not the derivative across a change of the inlier set",
            stacklevel=3,
        )


def check_sensitivity(solve: Callable, params, direction, *, eps: float = 1e-6, attr="X"):
    """Directional derivative along ``direction`` (pytree like ``params``) by autodiff (JVP through
    the solver) and by central finite differences. Returns ``(autodiff (6,), finite_diff (6,))``."""
    f = _tangent_fn(solve, params, attr)
    _, ad = jax.jvp(f, (params,), (direction,))
    plus = jax.tree_util.tree_map(lambda p, d: p + eps * d, params, direction)
    minus = jax.tree_util.tree_map(lambda p, d: p - eps * d, params, direction)
    fd = (f(plus) - f(minus)) / (2.0 * eps)
    return np.asarray(ad), np.asarray(fd)


def predicted_std_sensitivity(solve: Callable, params, *, index: int | None = None):
    """Gradient of the reported 1-sigma (``result.std``, or one entry of it) w.r.t. ``params``:
    how a noise or design parameter changes the predicted uncertainty."""
    if index is None:
        return jax.jacrev(lambda p: jnp.asarray(solve(p).std))(params)
    return jax.grad(lambda p: jnp.asarray(solve(p).std)[index])(params)
