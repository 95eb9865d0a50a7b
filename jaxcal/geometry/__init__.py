"""Geometric calibration: lines, planes, groove tool frames, cube corners, cylinders, spheres,
pivots, and the flange-mounted laser."""

from ._cube import fit_cube_corner
from ._cylinder import CylinderFit, fit_cylinder
from ._frame import FrameFit
from ._groove import groove_frame, mean_pose, probe_tips, tool_frame_from_probe
from ._laser import LaserFit, calibrate_laser, laser_points
from ._line import LineFit, fit_line
from ._pivot import PivotFit, pivot_calibration
from ._plane import PlaneFit, fit_plane
from ._sphere import SphereFit, fit_sphere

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
    "PivotFit",
    "pivot_calibration",
    "SphereFit",
    "fit_sphere",
    "CylinderFit",
    "fit_cylinder",
    "fit_cube_corner",
    "LaserFit",
    "calibrate_laser",
    "laser_points",
]
