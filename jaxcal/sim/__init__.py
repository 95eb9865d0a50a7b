"""Simulators with ground truth: robots, sensors, noise and scenes for every calibration problem."""

from ._arm import *  # noqa: F401,F403
from ._arm import __all__ as _arm_all
from ._cells import *  # noqa: F401,F403
from ._cells import __all__ as _cells_all
from ._geometry import *  # noqa: F401,F403
from ._geometry import __all__ as _geometry_all
from ._handeye import *  # noqa: F401,F403
from ._kinematics import *  # noqa: F401,F403
from ._kinematics import __all__ as _kinematics_all
from ._handeye import __all__ as _handeye_all
from ._parallel import *  # noqa: F401,F403
from ._parallel import __all__ as _parallel_all

# Several modules re-export shared samplers (e.g. latin_hypercube): list each name once.
__all__ = list(dict.fromkeys([*_handeye_all, *_cells_all, *_geometry_all, *_arm_all, *_parallel_all,
                                  *_kinematics_all]))
