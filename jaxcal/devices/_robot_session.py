"""Robot pose stream session: listen to a controller script's ``$P`` lines."""

from __future__ import annotations

import time

from ._robot_stream import RobotStreamDecoder
from ._session import Session
from ._transport import Sample

__all__ = ["RobotPoseStream"]


class RobotPoseStream(Session):
    """Poses streamed by a robot controller (see ``examples/`` for the KUKA, Staubli and UR
    scripts).

    Samples carry :class:`~jaxcal.devices.RobotPose` records (``.T`` is ``T_base_flange`` in mm),
    ``frame`` the controller's line counter and ``t`` the host receive time.

    Args:
        port: a serial URL (device path, pty path, ``loop://``, or ``socket://host:port``).
        convention: how a, b, c make a rotation (``"kuka"``, ``"staubli"``, ``"rotvec"``).
    """

    device = "robot"

    def __init__(
        self, port: str, *, baudrate: int = 115200, convention: str = "kuka", **session_options
    ) -> None:
        super().__init__(port, baudrate=baudrate, **session_options)
        self._decoder = RobotStreamDecoder(convention)

    @property
    def decoder(self) -> RobotStreamDecoder:
        return self._decoder

    def _startup(self) -> None:
        self.link.flush_input()  # stale lines from before we listened
        self._decoder.reset()

    def _poll(self) -> list[Sample]:
        data = self.link.read()
        t = time.time()
        return [Sample(t, self.device, r.seq, r) for r in self._decoder.feed(data)]
