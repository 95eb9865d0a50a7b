"""Simulated robot controller streaming ``$P`` pose lines of the scene's flange path."""

from __future__ import annotations

import time

from .._robot_stream import encode_robot_pose
from ._pty import Faults, PtySimulator
from ._scene import Scene

__all__ = ["RobotSimulator"]


class RobotSimulator(PtySimulator):
    """A controller script sending the flange pose ``rate_hz`` times a second (KUKA a, b, c)."""

    name = "robot"

    def __init__(
        self,
        faults: Faults | None = None,
        *,
        rate_hz: float = 100.0,
        scene: Scene | None = None,
        path: str | None = None,
    ) -> None:
        self.rate_hz = float(rate_hz)
        self.scene = scene if scene is not None else Scene()
        self.seq = 0
        self._t0 = time.monotonic()
        super().__init__(faults, path)

    def on_connect(self) -> None:
        self._next = time.monotonic()

    def corrupt(self, frame: bytes) -> bytes:
        i = len(frame) - 3  # last checksum digit: flip to another hex digit
        return frame[:i] + (b"0" if frame[i : i + 1] != b"0" else b"1") + frame[i + 1 :]

    def tick(self, now: float) -> None:
        n = 0
        wall = time.time() - now  # monotonic -> Unix time
        while self._next <= now and n < 100:
            # Sampled on the controller's cycle, even when this thread runs late.
            ms = int(round((self._next - self._t0) * 1000))
            t = wall + self._t0 + ms / 1000.0
            self.send_frame(encode_robot_pose(self.seq, ms, self.scene.flange_xyzabc(t)))
            self.seq += 1
            self._next += 1.0 / self.rate_hz
            n += 1
