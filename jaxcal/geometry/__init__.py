"""Geometric calibration: lines, planes, groove tool frames, cube corners, cylinders, spheres, pivots,
and the flange-mounted laser."""

from ._line import LineFit, fit_line
from ._plane import PlaneFit, fit_plane
from ._frame import FrameFit
from ._groove import groove_frame, mean_pose, probe_tips, tool_frame_from_probe

__all__: list[str] = [
    "LineFit",
    "fit_line",
    "PlaneFit",
    "fit_plane",
    "FrameFit",
    "groove_frame",
    "probe_tips",
    "tool_frame_from_probe",
    "mean_pose",
]
