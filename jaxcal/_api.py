"""The public API of jaxcal, imported explicitly (re-exports only).

``jaxcal/__init__.py`` serves these names on first attribute access (so ``import jaxcal.devices``
never imports JAX) and mirrors this list in its ``TYPE_CHECKING`` block for editors and type
checkers; ``tests/test_api.py`` keeps the two lists equal.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from . import geometry, handeye, io, kinematics, learn, lie, plot, sim, solve, study, vision  # noqa: E402
from .geometry import (  # noqa: E402
    CylinderFit,
    FrameFit,
    LaserFit,
    LineFit,
    PivotFit,
    PlaneFit,
    SphereFit,
    calibrate_laser,
    fit_cube_corner,
    fit_cylinder,
    fit_line,
    fit_plane,
    fit_sphere,
    groove_frame,
    laser_points,
    mean_pose,
    pivot_calibration,
    probe_tips,
    tool_frame_from_probe,
)
from .handeye import (  # noqa: E402
    CalibrationResult,
    hand_eye,
    robot_world_hand_eye,
    solve_axbycz,
    solve_axxb,
    solve_axyb,
)
from .kinematics import calibrate_kinematics, kinematic_hand_eye  # noqa: E402
from .solve import Pose, Result, Solution, Statistics, least_squares  # noqa: E402
from .vision import calibrate_camera  # noqa: E402

__all__ = [
    # subpackages
    "geometry",
    "handeye",
    "io",
    "kinematics",
    "learn",
    "lie",
    "plot",
    "sim",
    "solve",
    "study",
    "vision",
    # results and the least-squares driver
    "Result",
    "Statistics",
    "Solution",
    "Pose",
    "least_squares",
    # hand-eye family
    "CalibrationResult",
    "solve_axxb",
    "hand_eye",
    "solve_axyb",
    "robot_world_hand_eye",
    "solve_axbycz",
    # geometry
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
    # kinematics and vision
    "calibrate_kinematics",
    "kinematic_hand_eye",
    "calibrate_camera",
]
