"""The result of a manifold least-squares solve."""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float, Int, PyTree

from ._result import Result, pose_lines, value_line


class Solution(Result):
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
        rank: numerical rank of ``J^T J``; ``condition``: its condition number (``inf`` if
        singular). robust_weights: per-block IRLS weights (all ones without a robust loss).
        weights: the residual multipliers of the final solve (caller's weights, whitening by the
            estimated group noise, robust weights), shape of the residuals.
        status_code: integer code (see ``jaxcal.solve.status``); ``status`` is its message.
        names, dims, kinds: per unknown, its name, tangent dimension and ``"pose"`` or ``"vector"``.
    """

    x: PyTree
    information: Float[Array, "p p"]
    residuals: Array
    cost: Float[Array, ""]
    rms: Float[Array, ""]
    dof: Int[Array, ""]
    robust_weights: Array
    weights: Array
    names: tuple[str, ...] = eqx.field(static=True)
    dims: tuple[int, ...] = eqx.field(static=True)
    kinds: tuple[str, ...] = eqx.field(static=True)

    def blocks(self):
        """``(name, kind, slice)`` of each unknown's tangent coordinates in ``covariance``."""
        out, offset = [], 0
        for name, kind, dim in zip(self.names, self.kinds, self.dims, strict=True):
            out.append((name, kind, slice(offset, offset + dim)))
            offset += dim
        return out

    def title(self) -> str:
        return "least squares"

    def _summary_lines(self) -> list[str]:
        import jax

        lines = [
            f"status: {self.status}",
            f"steps: {int(self.num_steps)}   residual rms: {float(self.rms):.4g}"
            f"   dof: {int(self.dof)}   s^2: {float(self.noise_variance):.4g}",
            self.rank_line(),
        ]
        std = np.asarray(self.std)
        for (name, kind, sl), value in zip(
            self.blocks(), jax.tree_util.tree_leaves(self.x), strict=True
        ):
            if kind == "pose":
                lines += pose_lines(f"{name}: pose", value, std[sl], self.unit, matrix=False)
            else:
                lines.append(value_line(name, value, std[sl]))
        return lines
