"""Hand-eye calibration: AX=XB, robot-world AX=YB and multi-robot AXB=YCZ."""

from ._axbycz import solve_axbycz
from ._axxb import hand_eye, solve_axxb
from ._axyb import robot_world_hand_eye, solve_axyb
from ._result import CalibrationResult

__all__ = [
    "CalibrationResult",
    "solve_axxb",
    "hand_eye",
    "solve_axyb",
    "robot_world_hand_eye",
    "solve_axbycz",
]
