"""Learned pose-error compensation: PECNN (Zhou et al., Rev. Sci. Instrum. 2023) on equinox + optax.

``fit_pecnn(B, A, key)`` learns the robot motion ``A = f(B)`` from camera motions ``B`` directly, with
no explicit hand-eye ``X``, so it can absorb non-rigid errors (kinematic errors, camera bias).
"""

from ._features import *  # noqa: F401,F403
from ._features import __all__ as _features_all
from ._fit import *  # noqa: F401,F403
from ._fit import __all__ as _fit_all
from ._pecnn import *  # noqa: F401,F403
from ._pecnn import __all__ as _pecnn_all
from ._serial import *  # noqa: F401,F403
from ._serial import __all__ as _serial_all

__all__ = list(_pecnn_all) + list(_fit_all) + list(_features_all) + list(_serial_all)
