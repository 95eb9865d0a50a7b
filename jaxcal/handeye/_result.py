"""Result type shared by the hand-eye family (AX=XB, AX=YB, AXB=YCZ)."""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ..solve import _status
from ..solve._result import Result, pose_lines


def weak_message(cov_t, unit: str) -> str:
    """Status message of a weakly determined ``X`` from its ``(3, 3)`` translation covariance
    (``X``'s own axes): the worst-determined direction and its 1-sigma."""
    u = unit or "length units"
    hint = "; add motions that rotate about other axes"
    cov_t = np.asarray(cov_t, np.float64)
    if not np.all(np.isfinite(cov_t)):
        return (
            "weakly determined: a translation direction of X (along the motions' common rotation "
            "axis) is not determined at all (1-sigma inf)" + hint
        )
    evals, evecs = np.linalg.eigh(0.5 * (cov_t + cov_t.T))
    v = evecs[:, -1] * np.sign(evecs[np.argmax(np.abs(evecs[:, -1])), -1])
    return (
        f"weakly determined: translation of X along [{v[0]:.3f} {v[1]:.3f} {v[2]:.3f}] "
        f"(X's own axes) 1-sigma {np.sqrt(max(evals[-1], 0.0)):.3g} {u}" + hint
    )


class CalibrationResult(Result):
    """Calibrated transforms with their uncertainty.

    Attributes:
        X, Y, Z: ``(4, 4)`` estimates (``Y``/``Z`` are ``None`` where the problem has no such
        unknown). covariance: ``(6k, 6k)`` covariance of the right-perturbation tangents,
        ``[rotation (rad),
            translation (length)]`` per unknown in the order X, Y, Z (DESIGN.md). ``inf`` variance
            marks directions the data do not determine.
        std: square roots of the covariance diagonal.
        residual_rms_rotation: RMS rotation residual (rad) over the measurements used.
        residual_rms_translation: RMS translation residual (data's length unit).
        rank, condition: of the information matrix ``J^T J`` at the solution.
        noise_variance: ``s^2`` that scaled the covariance (1 when the caller gave the noise).
        num_steps: optimiser iterations (0 for closed forms).
        num_used: measurements (motions or poses) used; ``num_rejected``: skipped as ill-conditioned
        or
            rejected as outliers.
        inliers: boolean mask over the input measurements (all True without outlier rejection).
        outliers: boolean mask over the input measurements that the answer down-weights: a robust
            loss's final IRLS weight below 0.5 (``robust="auto"`` re-solved, ``"huber"``,
            ``"cauchy"``) or left out by RANSAC; under ``jit``/``vmap``/``grad`` with
            ``robust="auto"`` the poses beyond the chi-square cutoff at the (unchanged) non-robust
            answer. ``None`` where the problem does not report it (AX = YB, AXB = YCZ).
        status_code: integer (``jaxcal.solve.status``); ``status`` gives the message.
        method: the method that produced the estimate; unit: length unit for reports.
        input_correction: the largest Frobenius-norm change made to an input pose when snapping it
            onto SE(3) (rotations printed to 6 digits or stored in float32 are slightly off); 0 for
            exact input or inside ``jit``.
    """

    X: Float[Array, "4 4"]
    Y: Float[Array, "4 4"] | None
    Z: Float[Array, "4 4"] | None
    residual_rms_rotation: Float[Array, ""]
    residual_rms_translation: Float[Array, ""]
    num_used: Int[Array, ""]
    num_rejected: Int[Array, ""]
    inliers: Bool[Array, " n"]
    outliers: Bool[Array, " n"] | None = None
    method: str = eqx.field(static=True, default="")
    input_correction: float = eqx.field(static=True, default=0.0)

    @property
    def status(self):
        """As :attr:`Result.status`; a single weakly determined answer (nearly parallel rotation
        axes) names its weak direction and that direction's 1-sigma."""
        code = np.asarray(self.status_code)
        if code.ndim == 0 and int(code) == _status.WEAK:
            return weak_message(np.asarray(self.covariance)[3:6, 3:6], self.unit)
        return super().status

    def unknowns(self) -> list[tuple[str, Array]]:
        """``[(name, T)]`` of the solved unknowns, in covariance order."""
        return [(n, T) for n, T in (("X", self.X), ("Y", self.Y), ("Z", self.Z)) if T is not None]

    def plot(self, path, **kwargs) -> str:
        """PNG of the 1-sigma of every unknown and, where given or carried, the per-measurement
        residuals (see :func:`jaxcal.plot.plot_calibration`); returns the path."""
        from ..plot import plot_calibration

        return plot_calibration(self, path, **kwargs)

    def title(self) -> str:
        return self.method or "calibration"

    def _batch_lines(self) -> list[str]:
        line = self.outliers_line()
        return [line] if line else []

    def outliers_line(self) -> str:
        """``outliers: k of n poses down-weighted (#i, #j, ...)`` (0-based indices, as
        ``np.flatnonzero(r.outliers)``), or ``""`` when there are none (or the result does not
        report them). For a batch: how many problems have down-weighted poses."""
        if self.outliers is None:
            return ""
        out = np.asarray(self.outliers, bool)
        if not out.any():
            return ""
        if out.ndim > 1:
            per = out.reshape(-1, out.shape[-1]).any(-1)
            return (
                f"  outliers: {int(per.sum())} of {per.size} problems with down-weighted poses "
                f"({int(out.sum())} poses)"
            )
        idx = np.flatnonzero(out)
        shown = ", ".join(f"#{i}" for i in idx[:12]) + (", ..." if idx.size > 12 else "")
        return f"outliers: {idx.size} of {out.size} poses down-weighted ({shown})"

    def _summary_lines(self) -> list[str]:
        """Each transform (matrix, quaternion, xyz) with 1-sigma in degrees and the length unit,
        residual RMS, and the number of measurements used and rejected."""
        u = self.unit or "length units"
        std = np.asarray(self.std)
        lines = [
            f"method: {self.method}   status: {self.status}",
            f"measurements used: {int(self.num_used)}   rejected: {int(self.num_rejected)}   "
            f"steps: {int(self.num_steps)}",
            f"residual RMS: rotation {np.degrees(float(self.residual_rms_rotation)):.4g} deg, "
            f"translation {float(self.residual_rms_translation):.4g} {u}",
            self.rank_line(),
        ]
        line = self.outliers_line()
        if line:
            lines.insert(2, line)
        for k, (name, T) in enumerate(self.unknowns()):
            lines += pose_lines(f"{name} =", T, std[6 * k : 6 * k + 6], self.unit)
        if self.input_correction > 0:
            lines.append(
                f"input poses snapped onto SE(3): largest correction {self.input_correction:.2g} "
                "(Frobenius norm; rounding of printed or float32 poses)"
            )
        cond = float(self.condition)
        if np.isfinite(cond) and cond > 1e8 or int(self.rank) < std.size:
            lines.append(
                "warning: poorly conditioned: add motions with large rotations about different axes"
            )
        return lines
