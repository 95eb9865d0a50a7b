"""``jaxcal calibrate camera``: intrinsics from images of a target (detection with a progress
bar)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def add_camera_parser(sub) -> None:
    p = sub.add_parser(
        "camera",
        help="camera intrinsics and distortion from images of a target",
        description="Detect the target in every image (OpenCV, needs jaxcal[vision]), then fit the "
        "pinhole + Brown-Conrady camera (fx fy cx cy k1 k2 p1 p2 k3) by maximum likelihood over "
        "the reprojection error, with 1-sigma. Target spec: charuco:ROWSxCOLS:SQUARE:MARKER:DICT, "
        "chessboard:ROWSxCOLS:SQUARE or circles:ROWSxCOLS:SPACING[:asymmetric] (squares counted, "
        "lengths in your unit).",
    )
    p.add_argument("--images", required=True, help="directory of images")
    p.add_argument("--target", required=True, help="e.g. charuco:7x5:36.195:18.256:DICT_6X6_250")
    p.add_argument(
        "--fix", default="", help="comma-separated parameters to hold, e.g. k3 or p1,p2,k3"
    )
    p.add_argument(
        "--min-corners", type=int, default=6, help="skip images with fewer corners (default 6)"
    )
    p.add_argument(
        "--camera-out", metavar="PATH", help="write a ROS camera_info YAML (or .json) file"
    )
    p.add_argument("--json", metavar="PATH", help="write the result as JSON")
    p.add_argument(
        "--plot",
        metavar="PNG",
        help="per-image reprojection RMS and one image with detected "
        "(green) and reprojected (red) corners",
    )
    p.set_defaults(run=run_camera)


def run_camera(args) -> int:
    from .. import vision

    target = vision.parse_target(args.target)
    fixed = tuple(f.strip() for f in args.fix.split(",") if f.strip())
    obs = vision.detect(args.images, target, progress=sys.stderr.isatty())
    use = obs.counts >= args.min_corners
    for name, c in zip(obs.names, obs.counts, strict=False):
        if c < args.min_corners:
            print(f"skipping {name}: {c} corners (< {args.min_corners})", file=sys.stderr)
    if use.sum() < 2:
        raise ValueError(
            f"{args.images}: the target was found in {int(use.sum())} images, need at least 2"
        )
    sel = obs.select(use)
    cal = vision.calibrate_camera(sel.pixels, sel.mask, target.points, sel.image_size, fixed=fixed)
    print(
        f"images: {len(obs.names)} ({int(use.sum())} used)   image size: "
        f"{sel.image_size[0]}x{sel.image_size[1]}"
    )
    print(cal.summary())
    if args.camera_out:
        vision.save_camera(args.camera_out, cal.camera, sel.image_size)
        print(f"camera file: {args.camera_out}")
    if args.json:
        out = {
            "status": str(cal.status),
            "image_size": list(sel.image_size),
            "camera_matrix": np.asarray(cal.camera.K).tolist(),
            "dist_coeffs": np.asarray(cal.camera.dist).tolist(),
            "parameters": list(vision.PARAM_NAMES),
            "std": np.asarray(cal.std).tolist(),
            "covariance": np.asarray(cal.covariance).tolist(),
            "rms_px": float(cal.rms_px),
            "images": list(sel.names),
            "corners": np.asarray(cal.num_corners).tolist(),
            "per_image_rms_px": np.asarray(cal.per_image_rms_px).tolist(),
        }
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    if args.plot:
        _plot(args.plot, args.images, obs, sel, cal, target)
        print(f"plot: {args.plot}")
    return 0 if cal.ok else 1


def _plot(path, images, obs, sel, cal, target):
    from .. import vision
    from ._plot_vision import plot_reprojection

    per = np.asarray(cal.per_image_rms_px)
    worst = int(np.argmax(per))
    img = vision.load_images([Path(images) / sel.names[worst]])[0][0]
    m = np.asarray(sel.mask[worst])
    rep = np.asarray(cal.camera.project(cal.T_cam_target[worst], target.points))[m]
    plot_reprojection(
        path,
        sel.names,
        per,
        img,
        np.asarray(sel.pixels[worst])[m],
        rep,
        image_name=f"{sel.names[worst]} (worst image)",
        rms_px=float(cal.rms_px),
    )
