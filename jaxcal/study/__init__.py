"""Research workflows: Monte-Carlo noise sweeps, sensitivity by implicit gradients, pose-set
design."""

from ..plot import plot_sweep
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
]
