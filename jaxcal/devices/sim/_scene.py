"""A calibration scene for the simulators: a robot flange on a path, a tracked marker on the
flange, a camera, and a laser on the flange pointing at a table plane. numpy only.

All simulators evaluate the scene at the host's Unix time, so separate simulator processes agree and
a recording of the robot and the tracker together satisfies ``A X = X B`` with the truths below.
The path is either a smooth closed curve (default) or a tour of fixed stations, where the robot
dwells at each station (as in a real calibration run) and moves smoothly between them; stations can
come from a ``jaxcal.sim`` hand-eye problem (:meth:`Scene.from_hand_eye_problem`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._quat import matrix_from_quaternion, quaternion_from_matrix
from .._robot_stream import euler_to_matrix, matrix_to_euler

__all__ = ["Scene"]


def _pose(xyz, abc_deg) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = euler_to_matrix(*abc_deg, "kuka")
    T[:3, 3] = xyz
    return T


def _blend(T0: np.ndarray, T1: np.ndarray, a: float) -> np.ndarray:
    """Pose a fraction ``a`` of the way from T0 to T1 (slerp and lerp)."""
    q0, q1 = quaternion_from_matrix(T0[:3, :3]), quaternion_from_matrix(T1[:3, :3])
    if q0 @ q1 < 0:
        q1 = -q1
    th = np.arccos(np.clip(q0 @ q1, -1.0, 1.0))
    q = q0 if th < 1e-12 else (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / np.sin(th)
    T = np.eye(4)
    T[:3, :3] = matrix_from_quaternion(q)
    T[:3, 3] = (1 - a) * T0[:3, 3] + a * T1[:3, 3]
    return T


@dataclasses.dataclass(frozen=True)
class Scene:
    """Ground truth of the simulated cell (lengths in mm, angles in degrees).

    Attributes:
        T_flange_marker: the tracked marker in the flange frame (the hand-eye unknown).
        T_cam_base: the robot base in the tracker (camera) frame.
        T_flange_laser: the laser in the flange frame; the beam is the laser's +z axis.
        table_z_mm: height of the table plane ``z = table_z_mm`` in the base frame.
        laser_offset_mm: distance along the beam where the laser's measuring range starts.
        period_s: the default path repeats with this period.
        stations: optional ``(N, 4, 4)`` flange poses ``T_base_flange`` (mm) to tour instead.
        dwell_s, move_s: time at each station and for each move between stations.
    """

    T_flange_marker: np.ndarray = dataclasses.field(
        default_factory=lambda: _pose([12.0, -8.0, 95.0], [5, 10, -15])
    )
    T_cam_base: np.ndarray = dataclasses.field(
        default_factory=lambda: _pose([-250.0, 120.0, -1800.0], [170, 5, 175])
    )
    T_flange_laser: np.ndarray = dataclasses.field(
        default_factory=lambda: _pose([40.0, 0.0, 60.0], [0, 0, 0])
    )
    table_z_mm: float = 0.0
    laser_offset_mm: float = 65.0
    period_s: float = 40.0
    stations: np.ndarray | None = None
    dwell_s: float = 1.0
    move_s: float = 1.0

    @classmethod
    def from_hand_eye_problem(
        cls,
        problem,
        *,
        unit_scale: float = 1000.0,
        dwell_s: float = 1.0,
        move_s: float = 1.0,
        **kwargs,
    ) -> Scene:
        """A station tour from a ``jaxcal.sim.hand_eye_problem(..., setup="eye_to_hand")`` (one
        problem, no batch): the stations are its true ``T_base_gripper``, the camera is its ``X``
        (``T_base_cam``), the marker its ``Y`` (``T_gripper_target``). ``unit_scale`` converts the
        problem's lengths to mm (1000 for metres)."""

        def mm(T) -> np.ndarray:
            T = np.array(T, dtype=float)
            T[..., :3, 3] *= unit_scale
            return T

        G, X, Y, C = (
            mm(a)
            for a in (problem.T_base_gripper_true, problem.X, problem.Y, problem.T_cam_target_true)
        )
        if G.ndim != 3:
            raise ValueError("pass a single problem (no batch dimensions)")
        pred = np.linalg.inv(X) @ G @ Y
        if not np.allclose(pred, C, atol=1e-6 * max(1.0, unit_scale)):
            raise ValueError(
                "the problem must be eye_to_hand: T_cam_target = inv(X) T_base_gripper Y"
            )
        return cls(
            T_flange_marker=Y,
            T_cam_base=np.linalg.inv(X),
            stations=G,
            dwell_s=dwell_s,
            move_s=move_s,
            **kwargs,
        )

    def station_at(self, t: float) -> int | None:
        """Index of the station the robot dwells at at Unix time ``t`` (None while moving)."""
        if self.stations is None:
            return None
        step = self.dwell_s + self.move_s
        k, u = divmod(t % (len(self.stations) * step), step)
        return int(k) if u < self.dwell_s else None

    def T_base_flange(self, t: float) -> np.ndarray:
        """``T_base_flange`` at Unix time ``t`` (mm)."""
        if self.stations is None:
            x, y, z, a, b, c = self._curve(t)
            return _pose([x, y, z], [a, b, c])
        n, step = len(self.stations), self.dwell_s + self.move_s
        k, u = divmod(t % (n * step), step)
        k = int(k)
        if u < self.dwell_s:
            return self.stations[k].copy()
        s = (u - self.dwell_s) / self.move_s
        return _blend(
            self.stations[k], self.stations[(k + 1) % n], s * s * (3 - 2 * s)
        )  # smooth start/stop

    def flange_xyzabc(self, t: float) -> tuple[float, float, float, float, float, float]:
        """Robot pose at Unix time ``t``: x, y, z in mm, KUKA a, b, c in degrees."""
        if self.stations is None:
            return self._curve(t)
        T = self.T_base_flange(t)
        return (float(T[0, 3]), float(T[1, 3]), float(T[2, 3]), *matrix_to_euler(T[:3, :3], "kuka"))

    def _curve(self, t: float) -> tuple[float, float, float, float, float, float]:
        w = 2 * np.pi * (t % self.period_s) / self.period_s
        x = 600.0 + 120.0 * np.sin(w)
        y = 80.0 * np.sin(2 * w + 0.5)
        z = 150.0 + 15.0 * np.sin(3 * w)
        a = 20.0 * np.sin(w + 1.0)
        b = 8.0 * np.sin(2 * w)
        c = 180.0 + 8.0 * np.sin(3 * w + 0.3)
        c = (c + 180.0) % 360.0 - 180.0  # tool pointing down
        return (float(x), float(y), float(z), float(a), float(b), float(c))

    def T_cam_marker(self, t: float) -> np.ndarray:
        """What the tracker measures at time ``t``: the marker in the camera frame (mm)."""
        return self.T_cam_base @ self.T_base_flange(t) @ self.T_flange_marker

    def laser_distance_mm(self, t: float) -> float | None:
        """Laser reading at time ``t``: distance from the start of the measuring range to the table
        along the beam, in mm; None if the beam misses the table (points up or parallel)."""
        T = self.T_base_flange(t) @ self.T_flange_laser
        origin, beam = T[:3, 3], T[:3, 2]
        if beam[2] > -1e-9:
            return None
        return float((self.table_z_mm - origin[2]) / beam[2] - self.laser_offset_mm)
