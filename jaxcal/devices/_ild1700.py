"""Micro-Epsilon optoNCDT 1700 (ILD1700) binary protocol: measurement words and commands.

Wire format (optoNCDT 1700 operating instructions, "Digital interface RS422"): every measurement is
two bytes, high byte first. The high byte has bit 7 set and carries D13..D7, the low byte has bit 7
clear and carries D6..D0. The 14-bit value ``d`` maps to a distance in mm by
``x_mm = (d * 1.02 / 16368 - 0.01) * MR`` (``MR`` the measuring range in mm); values above 16368 are
error codes.
"""

from __future__ import annotations

import dataclasses
import struct

__all__ = [
    "ILD1700Reading",
    "ILD1700Decoder",
    "ILD1700_ERRORS",
    "ild1700_distance_mm",
    "ild1700_raw_from_distance",
    "encode_ild1700",
    "ild1700_command",
    "DAT_OUT_OFF",
    "DAT_OUT_ON",
    "GET_INFO",
]

# Raw codes the sensor sends instead of a distance.
ILD1700_ERRORS: dict[int, str] = {
    16370: "no_object",
    16372: "too_close",
    16374: "too_far",
    16376: "cannot_evaluate",
    16378: "laser_off",
    16380: "trigger_too_fast",
}
_MAX_DISTANCE_RAW = 16368

# Command words: high 16 bits the command, low 16 bits the length in 32-bit words (header included).
DAT_OUT_OFF = 0x20760002
DAT_OUT_ON = 0x20770002
GET_INFO = 0x20490002


def ild1700_distance_mm(raw: int, measuring_range_mm: float) -> float:
    """Distance in mm from the 14-bit value (valid for ``raw <= 16368``)."""
    return (raw * 1.02 / 16368.0 - 0.01) * measuring_range_mm


def ild1700_raw_from_distance(distance_mm: float, measuring_range_mm: float) -> int:
    """Nearest 14-bit value for a distance in mm, clipped to the valid range ``[0, 16368]``."""
    raw = round((distance_mm / measuring_range_mm + 0.01) * 16368.0 / 1.02)
    return int(min(max(raw, 0), _MAX_DISTANCE_RAW))


def encode_ild1700(raw: int) -> bytes:
    """The two wire bytes of one 14-bit value."""
    if not 0 <= raw < 1 << 14:
        raise ValueError(f"ILD1700 value must be in [0, 16383], got {raw}")
    return bytes((0x80 | (raw >> 7), raw & 0x7F))


def ild1700_command(word: int, payload: bytes = b"") -> bytes:
    """A binary command: ``"+++\\r"`` (enter command mode), ``"ILD1"``, the big-endian command
    word."""
    return b"+++\r" + b"ILD1" + struct.pack(">I", word) + payload


@dataclasses.dataclass(frozen=True)
class ILD1700Reading:
    """One measurement.

    Attributes:
        raw: the 14-bit value as sent.
        distance_mm: distance in mm from the sensor's measuring-range start, or None for an error
        code. error: None, or one of ``no_object, too_close, too_far, cannot_evaluate, laser_off,
            trigger_too_fast`` (or ``invalid`` for an undocumented value above 16368).
    """

    raw: int
    distance_mm: float | None
    error: str | None

    def to_json(self) -> dict:
        return {"raw": self.raw, "distance_mm": self.distance_mm, "error": self.error}


class ILD1700Decoder:
    """Incremental decoder of the measurement stream; never raises.

    A high byte (bit 7 set) followed by a low byte (bit 7 clear) is one reading. A low byte without
    a preceding high byte, or a high byte followed by another high byte, is dropped and counted in
    ``dropped_bytes``: this is how the decoder resynchronises after start-up or a lost byte.
    """

    def __init__(self, measuring_range_mm: float = 50.0) -> None:
        self.measuring_range_mm = float(measuring_range_mm)
        self.dropped_bytes = 0
        self.readings = 0
        self._high: int | None = None

    def reset(self) -> None:
        """Forget a half-received word (after a reconnect); counters are kept."""
        self._high = None

    def feed(self, data: bytes) -> list[ILD1700Reading]:
        out: list[ILD1700Reading] = []
        high = self._high
        for b in data:
            if b & 0x80:
                if high is not None:
                    self.dropped_bytes += 1  # previous high byte lost its partner
                high = b
            elif high is None:
                self.dropped_bytes += 1
            else:
                out.append(self._reading(((high & 0x7F) << 7) | b))
                high = None
        self._high = high
        self.readings += len(out)
        return out

    def _reading(self, raw: int) -> ILD1700Reading:
        if raw <= _MAX_DISTANCE_RAW:
            return ILD1700Reading(raw, ild1700_distance_mm(raw, self.measuring_range_mm), None)
        return ILD1700Reading(raw, None, ILD1700_ERRORS.get(raw, "invalid"))
