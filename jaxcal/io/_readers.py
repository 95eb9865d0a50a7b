"""Readers for published data sets and other tools' pose formats."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import _checks
from ._posefile import (
    PoseFileError,
    PoseSeries,
    _parse_float,
    _read_text,
    _unit_quaternion,
    poses_from_quaternions,
)


def load_ethz(path) -> PoseSeries:
    """ETH ASL ``hand_eye_calibration`` CSV: ``t, x, y, z, qx, qy, qz, qw`` without header, metres,
    scalar-LAST Hamilton quaternions (Furrer et al. FSR 2017 data sets). Repeated stamps (the Vicon
    stream has some) keep their first sample so stamps are strictly increasing."""
    path = Path(path)
    stamps, quats, xyz = [], [], []
    names = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
    for line, text in enumerate(_read_text(path).splitlines(), start=1):
        if not text.strip() or text.lstrip().startswith("#"):
            continue
        cells = text.split(",")
        if len(cells) != 8:
            raise PoseFileError(
                f"{path}: line {line}: expected 8 values t,x,y,z,qx,qy,qz,qw, got {len(cells)}"
            )
        v = [_parse_float(path, line, n, c) for n, c in zip(names, cells, strict=True)]
        stamps.append(v[0])
        xyz.append(v[1:4])
        quats.append(_unit_quaternion(path, line, np.array([v[7], v[4], v[5], v[6]])))
    if not stamps:
        raise PoseFileError(f"{path}: no poses in file")
    t = np.asarray(stamps)
    keep = np.concatenate([[True], np.diff(t) > 0])
    if np.any(np.diff(t[keep]) <= 0):
        raise PoseFileError(f"{path}: time stamps go backwards")
    T = poses_from_quaternions(np.asarray(quats)[keep], np.asarray(xyz)[keep])
    return PoseSeries(T, t[keep], "m", str(path))


def from_rt(R, t, unit: str = "") -> PoseSeries:
    """OpenCV-style separate rotations ``(N, 3, 3)`` (or Rodrigues vectors ``(N, 3)``) and
    translations ``(N, 3)`` to a :class:`PoseSeries`."""
    from ..lie import _so3 as so3

    R = _checks.as_numpy("from_rt R", R)
    t = _checks.as_numpy("from_rt t", t)
    if R.ndim == 2 and R.shape[1] == 3:
        _checks.check_finite("from_rt R", R)
        R = np.asarray(so3.exp_matrix(R))
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise ValueError(
            f"from_rt R: expected rotations (N, 3, 3) or rotation vectors (N, 3), got {R.shape}"
        )
    if t.size != 3 * len(R):
        raise ValueError(f"from_rt t: expected {len(R)} translations (N, 3), got shape {t.shape}")
    T = np.tile(np.eye(4), (len(R), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, t.reshape(len(R), 3)
    # OpenCV's float32 rotations and rounded prints are snapped onto SO(3) (within 1e-3).
    T, correction = _checks.rigid_poses("from_rt R", T)
    return PoseSeries(T, None, unit, "", correction)


def load_visp_yaml(path, unit: str = "m") -> PoseSeries:
    """ViSP pose files (``vpPoseVector`` YAML: ``data: [[tx], [ty], [tz], [tux], [tuy], [tuz]]``,
    translation then theta-u rotation vector); one file per pose or several ``data`` blocks."""
    path = Path(path)
    values = []
    for line, text in enumerate(_read_text(path).splitlines(), start=1):
        s = text.split("#", 1)[0].strip()
        if s.startswith("data:"):  # flow form on one line: data: [[tx], [ty], ...]
            s = s[len("data:") :].strip()
        if s.startswith("- [") or s.startswith("["):
            inner = s.lstrip("- ").replace("[", " ").replace("]", " ")
            values.extend(_parse_float(path, line, None, c) for c in inner.split(",") if c.strip())
    if not values or len(values) % 6:
        raise PoseFileError(
            f"{path}: expected blocks of 6 values (tx ty tz tux tuy tuz), got {len(values)}"
        )
    v = np.asarray(values).reshape(-1, 6)
    return from_rt(v[:, 3:], v[:, :3], unit)
