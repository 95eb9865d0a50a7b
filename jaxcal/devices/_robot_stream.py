"""Robot pose stream: jaxcal's line protocol for robot controllers (KUKA, Staubli, UR scripts).

One pose per line, ``$P,<seq>,<ms>,<x>,<y>,<z>,<a>,<b>,<c>*HH\\r\\n`` (NMEA-like): ``HH`` is the XOR
of the bytes between ``$`` and ``*`` as two hex digits; ``seq`` a counter, ``ms`` the controller
clock in milliseconds, x, y, z the flange position in the robot base frame in mm, a, b, c angles in
degrees.
"""

from __future__ import annotations

import dataclasses
import re
from functools import reduce

import numpy as np

__all__ = [
    "RobotPose",
    "RobotStreamDecoder",
    "encode_robot_pose",
    "euler_to_matrix",
    "matrix_to_euler",
    "CONVENTIONS",
]

# Name -> meaning of (a, b, c). Angles in degrees.
CONVENTIONS: dict[str, str] = {
    "kuka": "R = Rz(a) Ry(b) Rx(c)  (KUKA A, B, C; also ABB/Fanuc-style ZYX)",
    "staubli": "R = Rx(a) Ry(b) Rz(c)  (Staubli rx, ry, rz)",
    "rotvec": "(a, b, c) = rotation axis times angle in degrees (UR rx, ry, rz converted to "
    "degrees)",
}

_LINE = re.compile(
    rb"\$(P,(\d+),(-?\d+),([^,*]+),([^,*]+),([^,*]+),([^,*]+),([^,*]+),([^,*]+))\*([0-9A-Fa-f]{2})\r?\n\Z"
)
_MAX_LINE = 512  # bytes, from "$" to "\n": longer lines are dropped however they arrive


def _rx(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _ry(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def _rz(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def euler_to_matrix(a: float, b: float, c: float, convention: str = "kuka") -> np.ndarray:
    """3x3 rotation from three angles in degrees in the named convention (see ``CONVENTIONS``)."""
    a, b, c = np.deg2rad([a, b, c])
    if convention == "kuka":
        return _rz(a) @ _ry(b) @ _rx(c)
    if convention == "staubli":
        return _rx(a) @ _ry(b) @ _rz(c)
    if convention == "rotvec":
        v = np.array([a, b, c])
        th = float(np.linalg.norm(v))
        if th < 1e-15:
            return np.eye(3)
        k = v / th
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K
    raise ValueError(f"unknown convention {convention!r}; choose from {sorted(CONVENTIONS)}")


def matrix_to_euler(R: np.ndarray, convention: str = "kuka") -> tuple[float, float, float]:
    """Inverse of :func:`euler_to_matrix` (degrees); b in [-90, 90] for the Euler conventions."""
    R = np.asarray(R, dtype=float)
    lock = 1e-12  # |cos b| below this: gimbal lock, only a +- c is defined; take c = 0
    if convention == "kuka":
        b = np.arcsin(np.clip(-R[2, 0], -1.0, 1.0))
        if np.hypot(R[0, 0], R[1, 0]) < lock:
            a, c = np.arctan2(-R[0, 1], R[1, 1]), 0.0
        else:
            a = np.arctan2(R[1, 0], R[0, 0])
            c = np.arctan2(R[2, 1], R[2, 2])
    elif convention == "staubli":
        b = np.arcsin(np.clip(R[0, 2], -1.0, 1.0))
        if np.hypot(R[0, 0], R[0, 1]) < lock:
            a, c = np.arctan2(R[2, 1], R[1, 1]), 0.0
        else:
            a = np.arctan2(-R[1, 2], R[2, 2])
            c = np.arctan2(-R[0, 1], R[0, 0])
    elif convention == "rotvec":
        th = np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))
        if th < 1e-12:
            return (0.0, 0.0, 0.0)
        w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
        if np.pi - th < 1e-6:  # near 180 deg the skew part vanishes: use the symmetric part
            k = np.sqrt(np.maximum((np.diag(R) + 1) / 2, 0))
            k *= np.where(w >= 0, 1.0, -1.0)
        else:
            k = w / (2 * np.sin(th))
        v = np.rad2deg(th) * k / np.linalg.norm(k)
        return (float(v[0]), float(v[1]), float(v[2]))
    else:
        raise ValueError(f"unknown convention {convention!r}; choose from {sorted(CONVENTIONS)}")
    return (float(np.rad2deg(a)), float(np.rad2deg(b)), float(np.rad2deg(c)))


@dataclasses.dataclass(frozen=True)
class RobotPose:
    """One streamed robot pose.

    Attributes:
        seq: the controller's line counter.
        time_ms: the controller clock in ms.
        xyzabc: (x, y, z) in mm and (a, b, c) in degrees, as sent.
        convention: how (a, b, c) make a rotation (see ``CONVENTIONS``).
    """

    seq: int
    time_ms: int
    xyzabc: tuple[float, float, float, float, float, float]
    convention: str = "kuka"

    @property
    def T(self) -> np.ndarray:
        """``T_base_flange``: 4x4 pose of the flange in the robot base frame, translation in mm."""
        x, y, z, a, b, c = self.xyzabc
        T = np.eye(4)
        T[:3, :3] = euler_to_matrix(a, b, c, self.convention)
        T[:3, 3] = (x, y, z)
        return T

    def to_json(self) -> dict:
        return {"seq": self.seq, "time_ms": self.time_ms, "xyzabc": list(self.xyzabc)}


def _xor(data: bytes) -> int:
    return reduce(lambda a, b: a ^ b, data, 0)


def encode_robot_pose(
    seq: int, time_ms: int, xyzabc: tuple[float, ...], decimals: int = 4
) -> bytes:
    """Wire bytes of one pose line (what the controller scripts send)."""
    fields = ",".join(f"{v:.{decimals}f}" for v in xyzabc)
    payload = f"P,{seq},{time_ms},{fields}".encode("ascii")
    return b"$" + payload + b"*%02X\r\n" % _xor(payload)


class RobotStreamDecoder:
    """Incremental decoder of the pose stream; never raises.

    Lines with a wrong checksum are dropped and counted in ``checksum_errors``; other bytes that
    form no pose (noise, torn lines, lines longer than 512 bytes from ``$`` to the newline, numbers
    that do not convert) are counted in ``dropped_bytes``. A ``$`` always starts a new line, so a
    line torn by a lost byte costs only itself.
    """

    def __init__(self, convention: str = "kuka") -> None:
        euler_to_matrix(0, 0, 0, convention)  # validate the name early
        self.convention = convention
        self.checksum_errors = 0
        self.dropped_bytes = 0
        self._buf = bytearray()

    def reset(self) -> None:
        """Forget a half-received reply (after a reconnect); counters are kept."""
        self._buf.clear()

    def feed(self, data: bytes) -> list[RobotPose]:
        buf = self._buf
        buf += data
        out: list[RobotPose] = []
        while True:
            start = buf.find(b"$")
            if start < 0:
                self.dropped_bytes += len(buf)
                buf.clear()
                break
            if start:
                self.dropped_bytes += start
                del buf[:start]
            end = buf.find(b"\n")
            restart = buf.find(b"$", 1, end if end >= 0 else len(buf))
            if restart > 0:  # torn line: a new one began before this one ended
                self.dropped_bytes += restart
                del buf[:restart]
                continue
            if end < 0:
                if len(buf) > _MAX_LINE:
                    self.dropped_bytes += len(buf)
                    buf.clear()
                break
            line = bytes(buf[: end + 1])
            del buf[: end + 1]
            if len(line) > _MAX_LINE:  # arrived in one piece: the same limit as while it grows
                self.dropped_bytes += len(line)
                continue
            rec = self._parse(line)
            if rec is not None:
                out.append(rec)
        return out

    def _parse(self, line: bytes) -> RobotPose | None:
        m = _LINE.match(line)
        if m is None:
            self.dropped_bytes += len(line)
            return None
        if _xor(m.group(1)) != int(m.group(10), 16):
            self.checksum_errors += 1
            return None
        try:
            seq, ms = int(m.group(2)), int(m.group(3))  # ValueError past int's digit limit
            vals = tuple(float(m.group(i)) for i in range(4, 10))
        except ValueError:
            self.dropped_bytes += len(line)
            return None
        if not all(np.isfinite(vals)):
            self.dropped_bytes += len(line)
            return None
        return RobotPose(seq, ms, vals, self.convention)  # type: ignore[arg-type]
