"""Simulated optoNCDT 1700 laser: a binary measurement stream plus the binary command set."""

from __future__ import annotations

import struct
import time

from .._ild1700 import DAT_OUT_OFF, DAT_OUT_ON, GET_INFO, encode_ild1700, ild1700_raw_from_distance
from ._pty import Faults, PtySimulator
from ._scene import Scene

__all__ = ["ILD1700Simulator", "ILD1700_ERROR_UNKNOWN_COMMAND"]

ILD1700_ERROR_UNKNOWN_COMMAND = 0x0001  # error word the simulator sends for unknown commands


def ild1700_reply(cmd: int, payload: bytes = b"", error: int | None = None) -> bytes:
    """``"ILD1"``, the echoed command with 0x8000 (0xC000 on error) set, the length in 32-bit words
    (header included), then the payload or the error word. Big-endian."""
    if error is not None:
        return b"ILD1" + struct.pack(">HHI", cmd | 0xC000, 3, error)
    return b"ILD1" + struct.pack(">HH", cmd | 0x8000, 2 + len(payload) // 4) + payload


class ILD1700Simulator(PtySimulator):
    """An ILD1700 streaming ``rate_hz`` readings of the scene's laser distance (or, without a scene,
    a slow sine) with the commands DAT_OUT_OFF, DAT_OUT_ON and GET_INFO (payload: serial number,
    article number, measuring range in mm as u32 words, firmware version as 4 ASCII bytes).

    Faults: ``corrupt`` loses the low byte of a word; noise is only low bytes (bit 7 clear) and only
    after an intact word, since noise that forms a valid word is indistinguishable from a reading.
    ``ignore_commands=True`` simulates a receive-only cable (the sensor's RX not wired): commands
    are never seen and never answered, the stream just goes on.
    """

    name = "ild1700"

    def __init__(
        self,
        faults: Faults | None = None,
        *,
        rate_hz: float = 1000.0,
        measuring_range_mm: float = 50.0,
        scene: Scene | None = None,
        serial_number: int = 1700123,
        path: str | None = None,
        ignore_commands: bool = False,
    ) -> None:
        self.ignore_commands = bool(ignore_commands)
        self.rate_hz = float(rate_hz)
        self.measuring_range_mm = float(measuring_range_mm)
        self.scene = scene if scene is not None else Scene()
        self.serial_number = serial_number
        self._last_intact = True
        super().__init__(faults, path)

    def on_connect(self) -> None:
        self.streaming = True  # the sensor streams from power-up
        self._inbuf = b""
        self._next = time.monotonic()

    def value_at(self, t: float) -> int:
        d = self.scene.laser_distance_mm(t)
        if d is None or d < 0:
            return 16372 if d is not None else 16370  # too close / no object
        if d > self.measuring_range_mm:
            return 16374
        return ild1700_raw_from_distance(d, self.measuring_range_mm)

    def noise(self) -> bytes:
        if not self._last_intact:
            return b""
        return bytes(int(b) & 0x7F for b in self.rng.integers(0, 256, int(self.rng.integers(1, 5))))

    def corrupt(self, frame: bytes) -> bytes:
        return frame[:1]

    def tick(self, now: float) -> None:
        if not self.streaming:
            self._next = now
            return
        n = 0
        wall = time.time() - now  # monotonic -> Unix time
        while self._next <= now and n < 1000:
            ok_before = self.stats.frames_corrupted
            # Measured on the sensor's own schedule, even when this thread runs late.
            self.send_frame(encode_ild1700(self.value_at(wall + self._next)))
            self._last_intact = self.stats.frames_corrupted == ok_before
            self._next += 1.0 / self.rate_hz
            n += 1

    def on_input(self, data: bytes) -> None:
        if self.ignore_commands:
            return
        self._inbuf += data
        while True:
            i = self._inbuf.find(b"ILD1")
            if i < 0 or len(self._inbuf) < i + 8:
                self._inbuf = self._inbuf[-7:]
                return
            (word,) = struct.unpack(">I", self._inbuf[i + 4 : i + 8])
            self._inbuf = self._inbuf[i + 8 :]
            self._command(word)

    def _command(self, word: int) -> None:
        cmd = word >> 16
        if word == DAT_OUT_OFF:
            self.streaming = False
            reply = ild1700_reply(cmd)
        elif word == DAT_OUT_ON:
            reply = ild1700_reply(cmd)
        elif word == GET_INFO:
            payload = struct.pack(
                ">III4s",
                self.serial_number,
                2400000 + int(self.measuring_range_mm),
                int(self.measuring_range_mm),
                b"V1.2",
            )
            reply = ild1700_reply(cmd, payload)
        else:
            reply = ild1700_reply(cmd, error=ILD1700_ERROR_UNKNOWN_COMMAND)
        self._write(reply, force=True)
        if word == DAT_OUT_ON:
            self.streaming = True
            self._next = time.monotonic()
