"""The public API of jaxcal (re-exports only; ``jaxcal/__init__.py`` serves these names lazily)."""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from . import geometry, handeye, io, learn, lie, sim, solve, study  # noqa: E402
from . import kinematics  # noqa: E402
from .kinematics import calibrate_kinematics, kinematic_hand_eye  # noqa: E402
from .geometry import *  # noqa: E402,F401,F403
from .handeye import *  # noqa: E402,F401,F403
from .solve import Pose, Solution, least_squares  # noqa: E402
from . import vision  # noqa: E402
from .vision import calibrate_camera  # noqa: E402

__all__ = (
    ["geometry", "handeye", "io", "learn", "lie", "sim", "solve", "study"]
    + ["Pose", "Solution", "least_squares"]
    + ["kinematics", "calibrate_kinematics", "kinematic_hand_eye"]
    + ["vision", "calibrate_camera"]
    + list(handeye.__all__)
    + list(geometry.__all__)
)
