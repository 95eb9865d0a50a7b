"""Hand-eye calibration: AX=XB, robot-world AX=YB and multi-robot AXB=YCZ."""

from ._axbycz import *  # noqa: F401,F403
from ._axbycz import __all__ as _axbycz_all
from ._axxb import *  # noqa: F401,F403
from ._axxb import __all__ as _axxb_all
from ._axyb import *  # noqa: F401,F403
from ._axyb import __all__ as _axyb_all

from ._result import CalibrationResult  # noqa: E402

__all__ = ["CalibrationResult"] + list(_axxb_all) + list(_axyb_all) + list(_axbycz_all)
