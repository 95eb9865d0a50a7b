"""Camera files: ROS ``camera_info`` YAML, OpenCV ``FileStorage`` YAML/XML and JSON."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from ._camera import Camera

__all__ = ["save_camera", "load_camera"]


def save_camera(path, camera: Camera, image_size: tuple[int, int], name: str = "camera") -> Path:
    """Write ``camera`` as ROS ``camera_info`` YAML (``.yaml``/``.yml``, what ``camera_calibration``
    writes; ``plumb_bob`` = OpenCV's k1 k2 p1 p2 k3) or JSON (``.json``, the same fields)."""
    path = Path(path)
    K = np.asarray(camera.K, float)
    d = np.asarray(camera.dist, float)
    P = np.hstack([K, np.zeros((3, 1))])
    info = {
        "image_width": int(image_size[0]),
        "image_height": int(image_size[1]),
        "camera_name": name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": K.ravel().tolist()},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": d.tolist()},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": np.eye(3).ravel().tolist()},
        "projection_matrix": {"rows": 3, "cols": 4, "data": P.ravel().tolist()},
    }
    if path.suffix.lower() == ".json":
        path.write_text(json.dumps(info, indent=2) + "\n")
        return path
    lines = []
    for k, v in info.items():
        if isinstance(v, dict):
            lines += [
                f"{k}:",
                f"  rows: {v['rows']}",
                f"  cols: {v['cols']}",
                "  data: [" + ", ".join(repr(float(x)) for x in v["data"]) + "]",
            ]
        else:
            lines.append(f"{k}: {v}")
    path.write_text("\n".join(lines) + "\n")
    return path


def _ros_yaml(text: str, path: Path) -> dict:
    out, block = {}, None
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].rstrip()
        if not line.strip():
            continue
        m = re.match(r"^(\s*)([A-Za-z_]\w*)\s*:\s*(.*)$", line)
        if not m:
            raise ValueError(f"{path}: line {lineno}: cannot read {raw.strip()!r}")
        indent, key, value = m.groups()
        if indent and block is not None:
            out[block][key] = value
        else:
            block = key if value == "" else None
            out[key] = {} if value == "" else value
    return out


def _numbers(value, path, key) -> np.ndarray:
    if isinstance(value, dict):
        value = value.get("data", "")
    if isinstance(value, str):
        value = [v for v in value.strip().strip("[]").split(",") if v.strip()]
    try:
        return np.asarray([float(v) for v in value])
    except ValueError:
        raise ValueError(f"{path}: {key}: not a list of numbers") from None


def load_camera(path) -> tuple[Camera, tuple[int, int] | None]:
    """Read a camera file: ROS ``camera_info`` YAML or JSON (``camera_matrix``,
    ``distortion_coefficients``), OpenCV ``FileStorage`` YAML/XML (``camera_matrix`` or ``K``,
    ``distortion_coefficients``/``dist_coeffs``/``D``), or the shipped set's ``intrinsics: {fx, fy,
    cx, cy}``. Returns ``(camera, (width, height) or None)``."""
    from ..io._posefile import _read_text  # UTF-8 (a BOM dropped); errors name the file

    path = Path(path)
    text = _read_text(path)
    if text.lstrip().startswith("%YAML") or path.suffix.lower() == ".xml":
        from ._detect import require_cv2

        cv2 = require_cv2()
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        node = next(
            (
                fs.getNode(k)
                for k in ("camera_matrix", "K", "cameraMatrix")
                if not fs.getNode(k).empty()
            ),
            None,
        )
        if node is None:
            raise ValueError(f"{path}: no camera_matrix (or K) in the OpenCV file")
        K = node.mat()
        dn = next(
            (
                fs.getNode(k)
                for k in ("distortion_coefficients", "dist_coeffs", "D", "distCoeffs")
                if not fs.getNode(k).empty()
            ),
            None,
        )
        d = np.zeros(5) if dn is None else np.ravel(dn.mat())
        w, h = fs.getNode("image_width").real(), fs.getNode("image_height").real()
        fs.release()
        return _camera(K, d, path), ((int(w), int(h)) if w and h else None)
    info = json.loads(text) if path.suffix.lower() == ".json" else _ros_yaml(text, path)
    if "intrinsics" in info and isinstance(info["intrinsics"], dict) and "fx" in info["intrinsics"]:
        f = {k: float(v) for k, v in info["intrinsics"].items()}
        K = np.array([[f["fx"], 0, f["cx"]], [0, f["fy"], f["cy"]], [0, 0, 1]])
        return _camera(K, np.zeros(5), path), None
    if "camera_matrix" not in info:
        raise ValueError(
            f"{path}: no camera_matrix (ROS camera_info) or intrinsics (fx, fy, cx, cy)"
        )
    K = _numbers(info["camera_matrix"], path, "camera_matrix").reshape(3, 3)
    d = _numbers(info.get("distortion_coefficients", []), path, "distortion_coefficients")
    size = None
    if "image_width" in info and "image_height" in info:
        size = (int(info["image_width"]), int(info["image_height"]))
    return _camera(K, d, path), size


def _camera(K, d, path):
    d = np.ravel(np.asarray(d, float))
    if d.size == 0:
        d = np.zeros(5)
    if d.size not in (4, 5) and not (d.size > 5 and np.all(d[5:] == 0)):
        raise ValueError(f"{path}: {d.size} distortion coefficients; jaxcal models k1 k2 p1 p2 k3")
    try:
        return Camera(np.asarray(K, float), d[:5])
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
