"""Robot kinematic calibration: serial-chain models (standard/modified DH, Hayati, POE, URDF),
identification through :func:`jaxcal.least_squares`, identifiability and observability reports."""

from ._calibrate import (
    IdentifiabilityReport,
    KinematicCalibration,
    calibrate_kinematics,
    candidate_jacobians,
    identifiability,
)
from ._handeye import KinematicHandEye, kinematic_hand_eye
from ._identifiability import observability_indices, rank_revealing
from ._model import KinematicModel, from_dh, parallel_joints, with_hayati
from ._presets import ROBOTS, robot
from ._urdf import from_urdf

__all__ = [
    "calibrate_kinematics",
    "KinematicCalibration",
    "identifiability",
    "candidate_jacobians",
    "IdentifiabilityReport",
    "kinematic_hand_eye",
    "KinematicHandEye",
    "observability_indices",
    "rank_revealing",
    "KinematicModel",
    "from_dh",
    "parallel_joints",
    "with_hayati",
    "robot",
    "ROBOTS",
    "from_urdf",
]
