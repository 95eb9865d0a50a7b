"""Reader for the real eye-to-hand ChArUco set (``shared/data/rct_charuco``, robot_cal_tools
format)."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..lie import _se3 as se3

__all__ = ["RCTDataset", "load_rct_charuco"]


class RCTDataset(NamedTuple):
    """``images``: paths in ``cal_data.yaml`` order; ``T_base_wrist``: ``(N, 4, 4)`` in metres;
    ``K_nominal``/``K_calibrated``: the set's 3x3 intrinsics (no distortion given)."""

    images: list[Path]
    T_base_wrist: np.ndarray
    K_nominal: np.ndarray
    K_calibrated: np.ndarray | None


def _flat_yaml(path: Path) -> dict[str, float]:
    # The set's files are flat `key: number` maps (one nesting level for intrinsics); comments after
    # #.
    out = {}
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line or line.endswith(":"):
            continue
        key, sep, value = line.partition(":")
        if not sep:
            raise ValueError(f"{path}: line {lineno}: expected 'key: value', got {line!r}")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            raise ValueError(
                f"{path}: line {lineno}, key {key.strip()}: not a number: {value.strip()!r}"
            ) from None
    return out


def _pairs(path: Path) -> list[tuple[str, str]]:
    pairs, cur = [], {}
    for line in path.read_text().splitlines():
        line = line.strip()
        if line.startswith("- "):
            if cur:
                pairs.append(cur)
            cur = {}
            line = line[2:]
        if ":" in line:
            k, _, v = line.partition(":")
            cur[k.strip()] = v.strip()
    if cur:
        pairs.append(cur)
    return [(p["image"], p["pose"]) for p in pairs]


def _K(d: dict[str, float]) -> np.ndarray:
    return np.array([[d["fx"], 0.0, d["cx"]], [0.0, d["fy"], d["cy"]], [0.0, 0.0, 1.0]])


def load_rct_charuco(root) -> RCTDataset:
    """Read the set: ``cal_data.yaml`` pairs, wrist poses (``x y z`` m, quaternion ``qx qy qz qw``),
    nominal and calibrated intrinsics."""
    root = Path(root)
    images, poses = [], []
    for img, pose in _pairs(root / "cal_data.yaml"):
        d = _flat_yaml(root / pose)
        q = np.array([d["qw"], d["qx"], d["qy"], d["qz"]])
        q = q / np.linalg.norm(q)
        poses.append(np.asarray(se3.from_qt(q, np.array([d["x"], d["y"], d["z"]]))))
        images.append(root / img)
    cal = root / "camera_intr_calibrated.yaml"
    return RCTDataset(
        images,
        np.stack(poses),
        _K(_flat_yaml(root / "camera_intr.yaml")),
        _K(_flat_yaml(cal)) if cal.exists() else None,
    )
