"""The result of a manifold least-squares solve."""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float, Int, PyTree

from . import _status


class Solution(_status.StatusResult):
    """Estimate, covariance and diagnostics of :func:`jaxcal.least_squares`.

    Every array may carry leading batch dimensions when the solve was vmapped.

    Attributes:
        x: the estimate, same structure as the initial guess with each ``Pose`` replaced by its 4x4.
        covariance: ``(p, p)`` covariance of the tangent increment at the estimate, in the order of
            the unknowns; a pose contributes ``[rotation (rad), translation (length)]`` in its own
            frame (right perturbation). Directions the data do not determine have infinite variance.
        std: ``(p,)`` square roots of the covariance diagonal (``inf`` where undetermined).
        information: ``(p, p)`` ``J^T J`` of the (weighted) residuals at the estimate.
        residuals: final weighted residuals, in the shape the residual function returned.
        cost: ``0.5 * sum(residuals**2)``.
        rms: root mean square of the weighted residuals.
        noise_variance: ``s^2`` that scales the covariance (estimated ``|r|^2 / dof`` or 1 when the
            residuals were whitened by a known noise model).
        dof: residual degrees of freedom ``m - p`` (``m`` counts residuals with non-zero weight).
        num_steps: optimiser iterations over all stages (re-centring and IRLS included).
        rank: numerical rank of ``J^T J``; ``condition``: its condition number (``inf`` if singular).
        robust_weights: per-block IRLS weights (all ones without a robust loss).
        weights: the residual multipliers of the final solve (caller's weights, whitening by the
            estimated group noise, robust weights), shape of the residuals.
        status_code: integer code (see ``jaxcal.solve.status``); ``status`` is its message.
    """

    x: PyTree
    covariance: Float[Array, "p p"]
    std: Float[Array, " p"]
    information: Float[Array, "p p"]
    residuals: Array
    cost: Float[Array, ""]
    rms: Float[Array, ""]
    noise_variance: Float[Array, ""]
    dof: Int[Array, ""]
    num_steps: Int[Array, ""]
    rank: Int[Array, ""]
    condition: Float[Array, ""]
    robust_weights: Array
    weights: Array
    status_code: Int[Array, ""]
    names: tuple[str, ...] = eqx.field(static=True)
    dims: tuple[int, ...] = eqx.field(static=True)
    kinds: tuple[str, ...] = eqx.field(static=True)
    unit: str = eqx.field(static=True, default="")

    def blocks(self):
        """``(name, kind, slice)`` of each unknown's tangent coordinates in ``covariance``."""
        out, offset = [], 0
        for name, kind, dim in zip(self.names, self.kinds, self.dims):
            out.append((name, kind, slice(offset, offset + dim)))
            offset += dim
        return out

    def summary(self) -> str:
        """Readable table: each unknown with its 1-sigma (rotations in degrees, lengths in ``unit``)."""
        return format_summary(self)


def format_summary(sol: Solution) -> str:
    from ..lie import _se3 as se3

    code = np.asarray(sol.status_code)
    unit = f" {sol.unit}" if sol.unit else ""
    if code.ndim > 0:
        codes, counts = np.unique(code, return_counts=True)
        lines = [f"batch of {code.size} problems:"]
        lines += [f"  {n:6d} x {_status.message(c)}" for c, n in zip(codes, counts)]
        return "\n".join(lines)
    lines = [f"status: {sol.status}", f"steps: {int(sol.num_steps)}   residual rms: {float(sol.rms):.4g}"
             f"   dof: {int(sol.dof)}   s^2: {float(sol.noise_variance):.4g}"]
    lines.append(f"rank(J^T J): {int(sol.rank)} of {sum(sol.dims)}   condition: {float(sol.condition):.3g}")
    leaves = _leaves(sol.x)
    std = np.asarray(sol.std)
    for (name, kind, sl), value in zip(sol.blocks(), leaves):
        s = std[sl]
        if kind == "pose":
            q, t = (np.asarray(a) for a in se3.to_qt(value))
            lines.append(f"{name}: pose")
            lines.append("  quaternion (w, x, y, z): " + "  ".join(f"{v: .6f}" for v in q))
            lines.append(f"  translation{unit}: " + "  ".join(f"{v: .6f}" for v in t))
            lines.append("  1-sigma rotation (deg, about own x y z): " + "  ".join(f"{v:.4g}" for v in np.degrees(s[:3])))
            lines.append(f"  1-sigma translation{unit} (own x y z): " + "  ".join(f"{v:.4g}" for v in s[3:]))
        else:
            v = np.ravel(np.asarray(value))
            lines.append(f"{name}: " + "  ".join(f"{a:.6g} ± {b:.3g}" for a, b in zip(v, s)))
    return "\n".join(lines)


def _leaves(x):
    import jax

    return jax.tree_util.tree_leaves(x)
