"""A fixed calibration scene for the simulators: a robot flange on a smooth path, a tracked marker on
the flange, a camera, and a laser on the flange pointing at a table plane. numpy only.

All simulators evaluate the scene at the host's Unix time, so separate simulator processes agree and
a recording of the robot and the tracker together satisfies ``A X = X B`` with the truths below.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._robot_stream import euler_to_matrix

__all__ = ["Scene"]


def _pose(xyz, abc_deg) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = euler_to_matrix(*abc_deg, "kuka")
    T[:3, 3] = xyz
    return T


@dataclasses.dataclass(frozen=True)
class Scene:
    """Ground truth of the simulated cell (lengths in mm, angles in degrees).

    Attributes:
        T_flange_marker: the tracked marker in the flange frame (the hand-eye unknown ``X``).
        T_cam_base: the robot base in the tracker (camera) frame.
        T_flange_laser: the laser in the flange frame; the beam is the laser's +z axis.
        table_z_mm: height of the table plane ``z = table_z_mm`` in the base frame.
        laser_offset_mm: distance along the beam where the laser's measuring range starts.
        period_s: the flange path repeats with this period.
    """

    T_flange_marker: np.ndarray = dataclasses.field(default_factory=lambda: _pose([12.0, -8.0, 95.0], [5, 10, -15]))
    T_cam_base: np.ndarray = dataclasses.field(default_factory=lambda: _pose([-250.0, 120.0, -1800.0], [170, 5, 175]))
    T_flange_laser: np.ndarray = dataclasses.field(default_factory=lambda: _pose([40.0, 0.0, 60.0], [0, 0, 0]))
    table_z_mm: float = 0.0
    laser_offset_mm: float = 65.0
    period_s: float = 40.0

    def flange_xyzabc(self, t: float) -> tuple[float, float, float, float, float, float]:
        """Robot pose at Unix time ``t``: x, y, z in mm, KUKA a, b, c in degrees (tool pointing down)."""
        w = 2 * np.pi * (t % self.period_s) / self.period_s
        x = 600.0 + 120.0 * np.sin(w)
        y = 80.0 * np.sin(2 * w + 0.5)
        z = 150.0 + 15.0 * np.sin(3 * w)
        a = 20.0 * np.sin(w + 1.0)
        b = 8.0 * np.sin(2 * w)
        c = 180.0 + 8.0 * np.sin(3 * w + 0.3)
        c = (c + 180.0) % 360.0 - 180.0
        return (float(x), float(y), float(z), float(a), float(b), float(c))

    def T_base_flange(self, t: float) -> np.ndarray:
        """``T_base_flange`` at Unix time ``t`` (mm)."""
        x, y, z, a, b, c = self.flange_xyzabc(t)
        return _pose([x, y, z], [a, b, c])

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
