"""``jaxcal calibrate hand-eye --images DIR``: hand-eye from robot poses and images of a target.

Detection (OpenCV, with a progress bar), then the per-image PnP start and the maximum-likelihood
reprojection fit of :func:`jaxcal.vision.reprojection_hand_eye` (run by ``jaxcal.least_squares``),
the result with 1-sigma, and a PNG of the per-image reprojection RMS with one image's detected and
reprojected corners.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

_DESCRIPTION = """
From images (instead of --sensor): --images DIR holds one image of the target per row of --robot
(sorted by name, numerically where names are numbers); --target is the board
(charuco:ROWSxCOLS:SQUARE:MARKER:DICT, chessboard:ROWSxCOLS:SQUARE or circles:ROWSxCOLS:SPACING,
squares counted, lengths in the robot file's unit) and --camera its intrinsics file. Every detected
corner is one residual (maximum likelihood over the reprojection error, started from per-image PnP);
--refine-intrinsics also fits fx fy cx cy k1 k2 p1 p2 k3. Images with no or partial detections are
listed; each keeps its pose row."""

# Options of the pose-file path that mean nothing with --images.
_POSE_ONLY = (
    ("sensor", "--sensor"),
    ("bag", "--bag"),
    ("align", "--align"),
    ("ransac", "--ransac"),
    ("noise", "--noise"),
    ("sensor_inverse", "--sensor-inverse"),
)


def add_image_options(he) -> None:
    """The ``--images`` options of ``jaxcal calibrate hand-eye`` (and ``--eye-to-hand``)."""
    he.description = (he.description or "") + "\n" + _DESCRIPTION
    he.add_argument(
        "--eye-to-hand",
        dest="setup",
        action="store_const",
        const="eye-to-hand",
        help="same as --setup eye-to-hand",
    )
    g = he.add_argument_group("images of a target (instead of --sensor; needs jaxcal[vision])")
    g.add_argument("--images", metavar="DIR", help="directory of images, one per robot pose")
    g.add_argument("--target", metavar="SPEC", help="e.g. charuco:7x5:36.195:18.256:DICT_6X6_250")
    g.add_argument(
        "--camera",
        metavar="FILE",
        help="intrinsics: ROS camera_info YAML/JSON (as written by jaxcal calibrate camera "
        "--camera-out), OpenCV FileStorage YAML/XML",
    )
    g.add_argument(
        "--refine-intrinsics", action="store_true", help="also estimate the camera parameters"
    )
    g.add_argument(
        "--fix",
        default="",
        help="with --refine-intrinsics: parameters to hold, e.g. k3 or p1,p2,k3",
    )
    g.add_argument(
        "--min-corners",
        type=int,
        default=1,
        help="leave out images with fewer corners (default 1: every corner counts, there are "
        "no per-image unknowns)",
    )


def _check_args(args) -> None:
    given = [flag for name, flag in _POSE_ONLY if getattr(args, name, None)]
    if given:
        raise ValueError(
            f"--images takes the camera poses from the images: {', '.join(given)} cannot "
            f"be used with it"
        )
    if args.method != "lm":
        raise ValueError(
            f"--images fits the reprojection error by maximum likelihood (--method lm), "
            f"not --method {args.method}"
        )
    missing = [flag for flag in ("robot", "target", "camera") if not getattr(args, flag)]
    if missing:
        raise ValueError("--images needs " + " and ".join(f"--{m}" for m in missing))
    if not Path(args.images).is_dir():
        raise ValueError(f"--images {args.images}: not a directory")
    if not Path(args.camera).is_file():
        raise ValueError(f"--camera {args.camera}: no such file")
    if args.fix and not args.refine_intrinsics:
        raise ValueError(
            "--fix holds camera parameters of --refine-intrinsics; give both or neither"
        )
    if args.min_corners < 1:
        raise ValueError(f"--min-corners must be >= 1, got {args.min_corners}")


def _unit_check(G, C, unit: str) -> str | None:
    """A warning when the robot's and the target's lengths look like different units: the spread of
    the gripper positions and of the PnP target positions agree within a small factor for one rigid
    motion (lever arms aside), and differ by ~1000 for mm against m."""
    sg = float(np.sqrt(np.sum(np.var(G[:, :3, 3], 0))))
    sc = float(np.sqrt(np.sum(np.var(C[:, :3, 3], 0))))
    if sg <= 0 or sc <= 0 or not np.isfinite(sg / sc):
        return None
    ratio = sg / sc
    if 1 / 30 < ratio < 30:
        return None
    u = f" {unit}" if unit else ""
    return (
        f"warning: the robot positions spread {sg:.4g}{u} but the target positions seen "
        f"by the camera "
        f"(PnP, target spec units) {sc:.4g}: are --robot and --target in the same length unit?"
    )


def run_hand_eye_images(args) -> int:
    from .. import io, vision

    _check_args(args)
    target = vision.parse_target(args.target)
    camera, cam_size = vision.load_camera(args.camera)
    fixed = tuple(f.strip() for f in args.fix.split(",") if f.strip())
    bad = [f for f in fixed if f not in vision.PARAM_NAMES]
    if bad:
        raise ValueError(f"--fix: {bad} not among {', '.join(vision.PARAM_NAMES)}")
    robot = io.load_poses(args.robot, unit=args.unit or None)
    unit = args.unit or robot.unit
    setup = args.setup.replace("-", "_")
    try:
        obs = vision.detect(args.images, target, progress=sys.stderr.isatty())
    except ImportError as exc:  # OpenCV missing: say which extra installs it, without a traceback
        raise ValueError(str(exc)) from None
    n_img, P = len(obs.names), target.num_points
    if len(robot) != n_img:
        raise ValueError(
            f"{args.robot} has {len(robot)} poses but {args.images} has {n_img} images: pose row i "
            "pairs with the i-th image (sorted by name, numerically where names are numbers)"
        )
    if cam_size is not None and tuple(cam_size) != tuple(obs.image_size):
        raise ValueError(
            f"{args.camera} is for {cam_size[0]}x{cam_size[1]} images, {args.images} holds "
            f"{obs.image_size[0]}x{obs.image_size[1]}"
        )
    counts = obs.counts
    if counts.sum() == 0:
        raise ValueError(
            f"{args.images}: the target ({args.target}) was not detected in any of the {n_img} "
            "images (check rows x cols, which count squares, and the dictionary)"
        )
    use = counts >= args.min_corners
    for name, c in zip(obs.names, counts, strict=False):
        if c == 0:
            print(f"{name}: no detection (not used)", file=sys.stderr)
        elif c < args.min_corners:
            print(
                f"{name}: {c}/{P} corners, fewer than --min-corners {args.min_corners} (not used)",
                file=sys.stderr,
            )
        elif c < P:
            print(f"{name}: partial detection, {c}/{P} corners", file=sys.stderr)
    G = np.asarray(robot.T)[use]
    sel = obs.select(use)
    if args.max_poses is not None and args.max_poses < len(G):
        idx = np.sort(io.select_spread_poses(G, args.max_poses))
        keep = np.flatnonzero(use)[idx]
        use = np.zeros(n_img, bool)
        use[keep] = True
        G, sel = G[idx], sel.select(idx)
    px, mask = np.asarray(sel.pixels), np.asarray(sel.mask)
    start = mask.sum(-1) >= 6
    if start.sum() < 3:
        raise ValueError(
            f"{args.images}: {int(start.sum())} images with >= 6 corners; the PnP start needs at "
            "least 3 (and more stations for a useful hand-eye)"
        )
    # the start's own PnP call (same shapes: compiled once), for the unit check
    C = np.asarray(vision.solve_pnp(px, mask, target.points, camera, refine=False).T_cam_target)[
        start
    ]
    warning = _unit_check(G[start], C, unit)
    if warning:
        print(warning, file=sys.stderr)
    r = vision.reprojection_hand_eye(
        G,
        px,
        mask,
        target.points,
        camera,
        setup=setup,
        refine_intrinsics=args.refine_intrinsics,
        fixed=fixed,
        robust=None if args.robust in ("auto", "none") else args.robust,
        unit=unit,
    )
    per = np.full(n_img, np.nan)
    per[use] = np.asarray(r.per_image_rms_px)
    print(
        f"hand-eye from images ({args.setup}): {n_img} images, {int(use.sum())} used, "
        f"{int(mask.sum())} corners; target {target.kind} {target.rows}x{target.cols}; "
        f"image size {obs.image_size[0]}x{obs.image_size[1]}"
    )
    print(r.summary())
    cells = [
        f"{n} {c}/{P} " + (f"{v:.3f}" if np.isfinite(v) else "unused")
        for n, c, v in zip(obs.names, counts, per, strict=False)
    ]
    width = max(len(c) for c in cells) + 3
    print("per image (corners, reprojection rms px):")
    for i in range(0, len(cells), 4):
        print("  " + "".join(c.ljust(width) for c in cells[i : i + 4]).rstrip())
    if args.plot:
        _plot(args.plot, args.images, obs, use, per, r, target, setup, G)
        print(f"plot: {args.plot}")
    if args.json:
        _write_json(args.json, obs, use, per, r, unit, setup)
    if str(r.status) != "ok":
        print(f"jaxcal calibrate hand-eye: {r.status}", file=sys.stderr)
        return 1
    return 0


def predicted_corners(result, T_base_gripper, points, setup: str):
    """Corners predicted from the robot poses: ``project(camera, inv(X) inv(G_i) Y)``, ``G`` the
    gripper pose (eye-in-hand) or its inverse (eye-to-hand); ``(N, P, 2)``."""
    from ..lie import se3

    Ginv = (
        np.asarray(T_base_gripper)
        if setup == "eye_to_hand"
        else np.asarray(se3.inverse(T_base_gripper))
    )
    C = np.asarray(se3.inverse(result.X))[None] @ Ginv @ np.asarray(result.Y)[None]
    return np.asarray(result.camera.project(C, points))


def _plot(path, images, obs, use, per, r, target, setup, G):
    from .. import vision
    from ._plot_vision import plot_reprojection

    k = int(np.nanargmax(per))
    name = obs.names[k]
    row = int(np.searchsorted(np.flatnonzero(use), k))  # its row among the used images (G's rows)
    m = np.asarray(obs.mask[k])
    rep = predicted_corners(r, G[row : row + 1], target.points, setup)[0][m]
    img = vision.load_images([Path(images) / name])[0][0]
    plot_reprojection(
        path,
        obs.names,
        per,
        img,
        np.asarray(obs.pixels[k])[m],
        rep,
        corners=obs.counts,
        image_name=f"{name} (worst image): detected vs reprojected from its robot pose",
        rms_px=float(r.rms_px),
        title=f"hand-eye from images ({setup.replace('_', '-')}): {r.status}",
    )


def _write_json(path, obs, use, per, r, unit, setup) -> None:
    from ..vision import PARAM_NAMES

    doc = {
        "status": str(r.status),
        "setup": setup,
        "X": np.asarray(r.X).tolist(),
        "Y": np.asarray(r.Y).tolist(),
        "covariance": np.where(np.isfinite(r.covariance), r.covariance, None).tolist(),
        "std": [float(v) if np.isfinite(v) else None for v in np.asarray(r.std)],
        "parameters": [
            "X.rx",
            "X.ry",
            "X.rz",
            "X.tx",
            "X.ty",
            "X.tz",
            "Y.rx",
            "Y.ry",
            "Y.rz",
            "Y.tx",
            "Y.ty",
            "Y.tz",
        ]
        + (list(PARAM_NAMES) if r.refine_intrinsics else []),
        "rms_px": float(r.rms_px),
        "unit": unit,
        "method": "reprojection_lm",
        "refine_intrinsics": bool(r.refine_intrinsics),
        "camera_matrix": np.asarray(r.camera.K).tolist(),
        "dist_coeffs": np.asarray(r.camera.dist).tolist(),
        "images": list(obs.names),
        "corners": [int(c) for c in obs.counts],
        "used": [bool(u) for u in use],
        "per_image_rms_px": [float(v) if np.isfinite(v) else None for v in per],
        "num_used": int(use.sum()),
        "num_stations": len(obs.names),
        "num_steps": int(r.num_steps),
    }
    with open(path, "w") as fh:
        json.dump(doc, fh, indent=2)
        fh.write("\n")
