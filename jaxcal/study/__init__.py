"""Research workflows: Monte-Carlo noise sweeps, sensitivity by implicit gradients, pose-set
design, and the Cramér–Rao bound of hand-eye calibration under camera and robot noise."""

from ..plot import plot_sweep
from ._crb import (
    HandEyeCells,
    HandEyeCRB,
    camera_noise_covariance,
    cells_crb,
    cells_weighted_fit,
    coverage_per_dof,
    crb_weighted_fit,
    efficiency_ratio,
    hand_eye_cells,
    hand_eye_crb,
    perturb_camera_poses,
    perturb_robot_poses,
    residual_jacobians,
    robot_noise_covariance,
    tangent_errors,
)
from ._design import Selection, hand_eye_pose_jacobians, refine_design, select_poses
from ._monte_carlo import Sweep, monte_carlo
from ._sensitivity import check_sensitivity, predicted_std_sensitivity, sensitivity

__all__ = [
    "monte_carlo",
    "Sweep",
    "plot_sweep",
    "sensitivity",
    "check_sensitivity",
    "predicted_std_sensitivity",
    "select_poses",
    "refine_design",
    "hand_eye_pose_jacobians",
    "Selection",
    "hand_eye_crb",
    "HandEyeCRB",
    "cells_crb",
    "residual_jacobians",
    "hand_eye_cells",
    "HandEyeCells",
    "camera_noise_covariance",
    "robot_noise_covariance",
    "perturb_camera_poses",
    "perturb_robot_poses",
    "crb_weighted_fit",
    "cells_weighted_fit",
    "tangent_errors",
    "efficiency_ratio",
    "coverage_per_dof",
]
