"""Result type for fitted rigid frames (groove tool frames, cube corners)."""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float

from ..solve._result import Result, pose_lines


class FrameFit(Result):
    """A fitted frame ``T`` (4x4, maps frame coordinates to the data's frame) with its uncertainty.

    Attributes:
        T: ``(4, 4)`` the frame in the points' frame (e.g. ``T_cam_tool`` or ``T_marker_tool``).
        covariance: ``(6, 6)`` right-perturbation covariance ``T @ exp(delta)``, ``delta = [rotation
            (rad, about T's own axes), translation (length, along T's own axes)]``
            (docs/conventions.md).
        std: ``(6,)``.
        residual_rms: RMS of the point residuals (orthogonal distances) of the fit.
        noise_variance: ``s^2`` (per coordinate) that scaled the covariance.
        orthogonality_error: rad; groove frames ``|90 deg - angle(d_x, d_y)|`` of the raw line fits,
            cube corners the largest pairwise ``|90 deg - angle(n_i, n_j)|`` of the raw plane
            normals.
        gap: groove frames: length of the common perpendicular of the two groove lines (0 for
            coplanar grooves); cube corners: RMS of the raw planes' offsets at the fitted corner.
        rank, condition: of ``J^T J``; num_steps: optimiser iterations (0 for closed forms).
        status_code: ``jaxcal.solve.status``; method; unit.
        input_correction: for frames fitted from tracker poses (:func:`tool_frame_from_probe`), the
            largest Frobenius change made to an input pose when snapping it onto SE(3).
    """

    T: Float[Array, "4 4"]
    residual_rms: Float[Array, ""]
    orthogonality_error: Float[Array, ""]
    gap: Float[Array, ""]
    method: str = eqx.field(static=True, default="")
    input_correction: float = eqx.field(static=True, default=0.0)

    def title(self) -> str:
        return f"frame fit ({self.method})"

    def _summary_lines(self) -> list[str]:
        u = self.unit or "length units"
        out = [f"{self.title()}: {self.status}   steps: {int(self.num_steps)}"]
        out += pose_lines("", self.T, self.std, self.unit)
        out.append(
            f"residual RMS: {float(self.residual_rms):.4g} {u}   non-orthogonality of raw fits: "
            f"{np.degrees(float(self.orthogonality_error)):.3g} deg   gap: "
            f"{float(self.gap):.3g} {u}"
        )
        out.append(self.rank_line())
        if self.input_correction:
            out.append(
                f"input poses snapped to SE(3): largest correction {self.input_correction:.2g} "
                "(Frobenius)"
            )
        return out
