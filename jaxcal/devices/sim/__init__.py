"""Device simulators serving pseudo-terminals, with fault injection, for tests and for trying
``jaxcal record`` without hardware (``jaxcal simulate ild1700|polaris|robot``).

The simulated devices measure one shared :class:`Scene` (numpy ground truth, evaluated at Unix
time), so recordings of several simulators can be paired and calibrated against known truths.
"""

from ._ild1700 import ILD1700Simulator, ild1700_reply
from ._polaris import COMM_BAUD, PolarisSimulator
from ._pty import Faults, PtySimulator, SimStats
from ._robot import RobotSimulator
from ._scene import Scene

__all__ = [
    "Faults",
    "SimStats",
    "PtySimulator",
    "Scene",
    "ILD1700Simulator",
    "ild1700_reply",
    "PolarisSimulator",
    "COMM_BAUD",
    "RobotSimulator",
]
