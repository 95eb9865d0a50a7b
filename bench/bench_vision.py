"""jaxcal.vision benchmarks.

``real``: the real eye-to-hand ChArUco set (``shared/data/rct_charuco``, 15 usable images):
reprojection RMS (px) over all corners and leave-one-image-out prediction RMS (px) of the held-out
image's corners from its robot pose, for (a) OpenCV ``calibrateCamera`` + its per-image poses +
``calibrateHandEye`` (best of its five methods by training RMS), (b) pose-based
``jaxcal.hand_eye(method="lm")`` on the poses of ``jaxcal.calibrate_camera``, (c) reprojection LM
(:func:`jaxcal.vision.reprojection_hand_eye`) with those intrinsics, (d) reprojection LM refining
the intrinsics too.

``batch``: runs ``bench/bench_vision_batch.py`` (reprojection LM over many simulated cells: one
vmapped jaxcal call vs the OpenCV pipeline in a Python loop and vs
``scipy.optimize.least_squares``).

Run: ``.venv/bin/python -m bench.bench_vision real [--data DIR]`` or ``... batch [--cells 1000]``
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import cv2
import jax.numpy as jnp
import numpy as np

import jaxcal as jc
from jaxcal import vision
from jaxcal.lie import se3
from jaxcal.vision._handeye import target_pose

TGT = vision.charuco(7, 5, 0.036195, 0.018256, "DICT_6X6_250")
PTS = np.asarray(TGT.points)
CV = {
    "TSAI": cv2.CALIB_HAND_EYE_TSAI,
    "PARK": cv2.CALIB_HAND_EYE_PARK,
    "HORAUD": cv2.CALIB_HAND_EYE_HORAUD,
    "ANDREFF": cv2.CALIB_HAND_EYE_ANDREFF,
    "DANIILIDIS": cv2.CALIB_HAND_EYE_DANIILIDIS,
}


def _default_data() -> Path:
    for p in Path(__file__).resolve().parents:
        if (p / "shared" / "data" / "rct_charuco").is_dir():
            return p / "shared" / "data" / "rct_charuco"
    return Path(os.environ.get("JAXCAL_DATA", "/nonexistent")) / "rct_charuco"


def _mat(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.ravel(t)
    return T


def predicted(cam, X, Y, T_base_wrist):
    """Corners predicted from the robot poses (eye-to-hand: C_i = inv(X) T_base_wrist_i Y)."""
    C = se3.inverse(jnp.asarray(X))[None] @ jnp.asarray(T_base_wrist) @ jnp.asarray(Y)[None]
    return np.asarray(cam.project(C, PTS))


def rms(cam, X, Y, T, px, m):
    e = np.sum((predicted(cam, X, Y, T) - px) ** 2, -1)[m]
    return float(np.sqrt(np.mean(e))), e


def fit_opencv(T, px, m, size):
    objp = [PTS[mi] for mi in m]
    imgp = [p[mi] for p, mi in zip(px, m, strict=False)]
    _, K, d, rv, tv = cv2.calibrateCamera(objp, imgp, size, None, None)
    cam = vision.Camera(K, d.ravel())
    C = np.stack([_mat(cv2.Rodrigues(r)[0], t) for r, t in zip(rv, tv, strict=False)])
    Tinv = np.asarray(se3.inverse(T))  # eye-to-hand: gripper2base <- base2gripper
    best = None
    for name, flag in CV.items():
        R, t = cv2.calibrateHandEye(
            list(Tinv[:, :3, :3]),
            list(Tinv[:, :3, 3:]),
            list(C[:, :3, :3]),
            list(C[:, :3, 3:]),
            method=flag,
        )
        X = _mat(R, t)
        Y = np.asarray(target_pose(X, T, C, "eye_to_hand"))
        r = rms(cam, X, Y, T, px, m)[0]
        if best is None or r < best[0]:
            best = (r, name, X, Y)
    return cam, best[2], best[3], best[1]


def fit_jaxcal(T, px, m, size):
    c = jc.calibrate_camera(px, m, PTS, size)
    C = c.T_cam_target
    Xb = jc.hand_eye(T, C, setup="eye_to_hand", method="lm").X
    Yb = target_pose(Xb, T, C, "eye_to_hand")
    rc = vision.reprojection_hand_eye(T, px, m, PTS, c.camera, setup="eye_to_hand", X0=Xb, Y0=Yb)
    rd = vision.reprojection_hand_eye(
        T, px, m, PTS, c.camera, setup="eye_to_hand", X0=rc.X, Y0=rc.Y, refine_intrinsics=True
    )
    return (
        {"b": (c.camera, Xb, Yb), "c": (rc.camera, rc.X, rc.Y), "d": (rd.camera, rd.X, rd.Y)},
        rc,
        rd,
    )


def real(data: Path):
    ds = vision.load_rct_charuco(data)
    obs = vision.detect(ds.images, TGT)
    keep = obs.counts >= 6
    T = ds.T_base_wrist[keep]
    px, m = np.asarray(obs.pixels)[keep], np.asarray(obs.mask)[keep]
    n = len(T)
    size = obs.image_size
    labels = {
        "a": "(a) OpenCV calibrateCamera + calibrateHandEye",
        "b": "(b) pose-based hand_eye lm",
        "c": "(c) reprojection lm",
        "d": "(d) reprojection lm + intrinsics",
    }
    t0 = time.perf_counter()
    cam_a, Xa, Ya, best = fit_opencv(T, px, m, size)
    fits, rc, rd = fit_jaxcal(T, px, m, size)
    fits["a"] = (cam_a, Xa, Ya)
    full = {k: rms(*fits[k], T, px, m)[0] for k in "abcd"}
    t_full = time.perf_counter() - t0
    held = {k: [] for k in "abcd"}
    t0 = time.perf_counter()
    for k in range(n):
        tr = np.arange(n) != k
        f, _, _ = fit_jaxcal(T[tr], px[tr], m[tr], size)
        f["a"] = fit_opencv(T[tr], px[tr], m[tr], size)[:3]
        for key in "abcd":
            held[key].append(rms(*f[key], T[k : k + 1], px[k : k + 1], m[k : k + 1])[1])
    t_loo = time.perf_counter() - t0
    print(
        f"real eye-to-hand ChArUco set: {n} images with >= 6 corners, {int(m.sum())} corners; "
        f"OpenCV's best hand-eye method: {best}"
    )
    print(f"full fit {t_full:.1f} s, leave-one-out {t_loo:.1f} s (compilation included)\n")
    print(
        "| method | reprojection RMS, all images (px) | leave-one-image-out prediction RMS (px) |"
    )
    print("|---|---|---|")
    for key in "abcd":
        e = np.concatenate(held[key])
        print(f"| {labels[key]} | {full[key]:.3f} | {np.sqrt(np.mean(e)):.3f} |")
    print()
    print(rc.summary())
    print(rd.summary())


def batch(cells: int, scipy_cells: int):
    """Moved to ``bench/bench_vision_batch.py`` (numpy residual for scipy, ratios, both medians)."""
    from bench.bench_vision_batch import report, run

    print(report(run(cells, scipy_cells=scipy_cells)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    p = sub.add_parser("real")
    p.add_argument("--data", type=Path, default=_default_data())
    p = sub.add_parser("batch")
    p.add_argument("--cells", type=int, default=1000)
    p.add_argument("--scipy-cells", type=int, default=20)
    a = ap.parse_args()
    if a.what == "real":
        real(a.data)
    else:
        batch(a.cells, a.scipy_cells)


if __name__ == "__main__":
    main()
