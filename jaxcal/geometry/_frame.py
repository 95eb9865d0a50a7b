"""Result type for fitted rigid frames (groove tool frames, cube corners)."""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float, Int

from ..solve import _status
from . import _common as C


class FrameFit(_status.StatusResult):
    """A fitted frame ``T`` (4x4, maps frame coordinates to the data's frame) with its uncertainty.

    Attributes:
        T: ``(4, 4)`` the frame in the points' frame (e.g. ``T_cam_tool`` or ``T_marker_tool``).
        covariance: ``(6, 6)`` right-perturbation covariance ``T @ exp(delta)``, ``delta = [rotation
            (rad, about T's own axes), translation (length, along T's own axes)]`` (docs/conventions.md).
        std: ``(6,)``.
        residual_rms: RMS of the point residuals (orthogonal distances) of the fit.
        noise_variance: ``s^2`` (per coordinate) that scaled the covariance.
        orthogonality_error: rad; groove frames ``|90 deg - angle(d_x, d_y)|`` of the raw line fits,
            cube corners the largest pairwise ``|90 deg - angle(n_i, n_j)|`` of the raw plane normals.
        gap: groove frames: length of the common perpendicular of the two groove lines (0 for
            coplanar grooves); cube corners: RMS of the raw planes' offsets at the fitted corner.
        rank, condition: of ``J^T J``; num_steps: optimiser iterations (0 for closed forms).
        status_code: ``jaxcal.solve.status``; method; unit.
        input_correction: for frames fitted from tracker poses (:func:`tool_frame_from_probe`), the
            largest Frobenius change made to an input pose when snapping it onto SE(3).
    """

    T: Float[Array, "4 4"]
    covariance: Float[Array, "6 6"]
    std: Float[Array, "6"]
    residual_rms: Float[Array, ""]
    noise_variance: Float[Array, ""]
    orthogonality_error: Float[Array, ""]
    gap: Float[Array, ""]
    rank: Int[Array, ""]
    condition: Float[Array, ""]
    num_steps: Int[Array, ""]
    status_code: Int[Array, ""]
    method: str = eqx.field(static=True, default="")
    unit: str = eqx.field(static=True, default="")
    input_correction: float = eqx.field(static=True, default=0.0)

    def summary(self) -> str:
        lines = C.header(self, f"frame ({self.method})")
        if lines is not None:
            return "\n".join(lines)
        from ..lie import _se3 as se3

        u = self.unit or "length units"
        T = np.asarray(self.T)
        q, t = (np.asarray(a) for a in se3.to_qt(T))
        s = np.asarray(self.std)
        out = [f"frame fit ({self.method}): {self.status}   steps: {int(self.num_steps)}"]
        out += ["  [" + " ".join(f"{v: .6f}" for v in row) + "]" for row in T]
        out.append("  quaternion (w x y z): " + " ".join(f"{v: .6f}" for v in q))
        out.append(f"  xyz ({u}): " + " ".join(f"{v: .6f}" for v in t))
        out.append("  1-sigma rotation (deg, own axes): " + " ".join(f"{v:.3g}" for v in np.degrees(s[:3])))
        out.append(f"  1-sigma translation ({u}, own axes): " + " ".join(f"{v:.3g}" for v in s[3:]))
        out.append(
            f"residual RMS: {float(self.residual_rms):.4g} {u}   non-orthogonality of raw fits: "
            f"{np.degrees(float(self.orthogonality_error)):.3g} deg   gap: {float(self.gap):.3g} {u}"
        )
        out.append(f"rank(J^T J): {int(self.rank)} of 6   condition: {float(self.condition):.3g}")
        if self.input_correction:
            out.append(f"input poses snapped to SE(3): largest correction {self.input_correction:.2g} "
                       "(Frobenius)")
        return "\n".join(out)
