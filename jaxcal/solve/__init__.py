"""Manifold least squares: unknowns are pytrees of SE(3) poses and vectors, solved with optimistix
(Levenberg-Marquardt or Gauss-Newton), with covariance, robust losses and implicit gradients."""

from . import _status as status
from ._least_squares import least_squares, raise_for_status
from ._manifold import Pose, retract, unwrap
from ._result import Result, Statistics
from ._robust import irls_weights, robust_scale
from ._solution import Solution

__all__ = [
    "least_squares",
    "raise_for_status",
    "Pose",
    "Solution",
    "Result",
    "Statistics",
    "retract",
    "unwrap",
    "irls_weights",
    "robust_scale",
    "status",
]
