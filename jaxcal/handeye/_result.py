"""Result type shared by the hand-eye family (AX=XB, AX=YB, AXB=YCZ)."""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ..solve import _status


class CalibrationResult(_status.StatusResult):
    """Calibrated transforms with their uncertainty.

    Attributes:
        X, Y, Z: ``(4, 4)`` estimates (``Y``/``Z`` are ``None`` where the problem has no such unknown).
        covariance: ``(6k, 6k)`` covariance of the right-perturbation tangents, ``[rotation (rad),
            translation (length)]`` per unknown in the order X, Y, Z (docs/conventions.md). ``inf`` variance marks
            directions the data do not determine.
        std: square roots of the covariance diagonal.
        residual_rms_rotation: RMS rotation residual (rad) over the measurements used.
        residual_rms_translation: RMS translation residual (data's length unit).
        rank, condition: of the information matrix ``J^T J`` at the solution.
        noise_variance: ``s^2`` that scaled the covariance (1 when the caller gave the noise).
        num_steps: optimiser iterations (0 for closed forms).
        num_used: measurements (motions or poses) used; ``num_rejected``: skipped as ill-conditioned or
            rejected as outliers.
        inliers: boolean mask over the input measurements (all True without outlier rejection).
        status_code: integer (``jaxcal.solve.status``); ``status`` gives the message.
        method: the method that produced the estimate; unit: length unit for reports.
        input_correction: the largest Frobenius-norm change made to an input pose when snapping it
            onto SE(3) (rotations printed to 6 digits or stored in float32 are slightly off); 0 for
            exact input or inside ``jit``.
    """

    X: Float[Array, "4 4"]
    Y: Float[Array, "4 4"] | None
    Z: Float[Array, "4 4"] | None
    covariance: Float[Array, "p p"]
    std: Float[Array, " p"]
    residual_rms_rotation: Float[Array, ""]
    residual_rms_translation: Float[Array, ""]
    rank: Int[Array, ""]
    condition: Float[Array, ""]
    noise_variance: Float[Array, ""]
    num_steps: Int[Array, ""]
    num_used: Int[Array, ""]
    num_rejected: Int[Array, ""]
    inliers: Bool[Array, " n"]
    status_code: Int[Array, ""]
    method: str = eqx.field(static=True, default="")
    unit: str = eqx.field(static=True, default="")
    input_correction: float = eqx.field(static=True, default=0.0)

    def unknowns(self) -> list[tuple[str, Array]]:
        """``[(name, T)]`` of the solved unknowns, in covariance order."""
        return [(n, T) for n, T in (("X", self.X), ("Y", self.Y), ("Z", self.Z)) if T is not None]

    def plot(self, path, **kwargs) -> str:
        """PNG of the 1-sigma of every unknown and, where given or carried, the per-measurement
        residuals (see :func:`jaxcal.plot.plot_calibration`); returns the path."""
        from ..plot import plot_calibration

        return plot_calibration(self, path, **kwargs)

    def summary(self) -> str:
        """Readable table: each transform (matrix, quaternion, xyz) with 1-sigma in degrees and the
        length unit, residual RMS, and the number of measurements used and rejected."""
        from ..lie import _se3 as se3

        code = np.asarray(self.status_code)
        if code.ndim > 0:
            codes, counts = np.unique(code, return_counts=True)
            lines = [f"{self.method}: batch of {code.size} problems"]
            lines += [f"  {n:6d} x {_status.message(c)}" for c, n in zip(codes, counts)]
            return "\n".join(lines)
        u = self.unit or "length units"
        std = np.asarray(self.std)
        lines = [f"method: {self.method}   status: {self.status}"]
        lines.append(
            f"measurements used: {int(self.num_used)}   rejected: {int(self.num_rejected)}   "
            f"steps: {int(self.num_steps)}"
        )
        lines.append(
            f"residual RMS: rotation {np.degrees(float(self.residual_rms_rotation)):.4g} deg, "
            f"translation {float(self.residual_rms_translation):.4g} {u}"
        )
        cond = float(self.condition)
        lines.append(f"rank(J^T J): {int(self.rank)} of {std.size}   condition: {cond:.3g}")
        for k, (name, T) in enumerate(self.unknowns()):
            T = np.asarray(T)
            q, t = (np.asarray(a) for a in se3.to_qt(T))
            s = std[6 * k : 6 * k + 6] if std.size >= 6 * (k + 1) else np.full(6, np.nan)
            lines.append(f"{name} =")
            lines += ["  [" + " ".join(f"{v: .6f}" for v in row) + "]" for row in T]
            lines.append("  quaternion (w x y z): " + " ".join(f"{v: .6f}" for v in q))
            lines.append(f"  xyz ({u}): " + " ".join(f"{v: .6f}" for v in t))
            lines.append("  1-sigma rotation (deg, own axes): " + " ".join(f"{v:.3g}" for v in np.degrees(s[:3])))
            lines.append(f"  1-sigma translation ({u}, own axes): " + " ".join(f"{v:.3g}" for v in s[3:]))
        if self.input_correction > 0:
            lines.append(
                f"input poses snapped onto SE(3): largest correction {self.input_correction:.2g} "
                "(Frobenius norm; rounding of printed or float32 poses)"
            )
        if np.isfinite(cond) and cond > 1e8 or int(self.rank) < std.size:
            lines.append(
                "warning: poorly conditioned: add motions with large rotations about different axes"
            )
        return "\n".join(lines)
