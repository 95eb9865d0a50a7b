"""``jaxcal calibrate <problem>``: pose/point files in, a result with 1-sigma out (``--json``
too)."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

_METHODS_AXXB = ("lm", "tsai", "park", "horaud", "andreff", "daniilidis")


def _common(p, unit_help="length unit of the files (mm, m)") -> None:
    p.add_argument("--unit", default="", help=unit_help)
    p.add_argument("--json", metavar="PATH", help="write the result as JSON")


def add_calibrate_parsers(sub) -> None:
    he = sub.add_parser(
        "hand-eye",
        help="AX=XB hand-eye from robot and sensor pose files, or robot poses and images",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "Hand-eye calibration. --robot holds T_base_gripper (the gripper in the "
            "robot base, from\n"
            "forward kinematics); --sensor holds T_cam_target (the target seen by the "
            "camera). Row i of\n"
            "both files is the same station, unless --align pairs two time-stamped streams.\n"
            "eye-in-hand: camera on the gripper, X = T_gripper_cam.  eye-to-hand: camera fixed,\n"
            "target on the gripper, X = T_base_cam."
        ),
    )
    he.add_argument("--robot", help="pose file of T_base_gripper (or --bag)")
    he.add_argument("--sensor", help="pose file of T_cam_target (or --bag)")
    he.add_argument(
        "--sensor-inverse",
        action="store_true",
        help="the sensor file holds T_target_cam (camera in the target frame); invert it",
    )
    he.add_argument("--setup", choices=("eye-in-hand", "eye-to-hand"), default="eye-in-hand")
    he.add_argument("--method", choices=_METHODS_AXXB, default="lm")
    he.add_argument(
        "--robust",
        choices=("auto", "huber", "cauchy", "none"),
        default="auto",
        help="loss per pose (method lm): auto (default) re-solves with Cauchy only where a pose's "
        "residual is beyond the chi-square cutoff and lists those poses; none: plain least squares "
        "(with --images: per corner, auto meaning none)",
    )
    he.add_argument("--ransac", action="store_true", help="reject outlier poses by RANSAC")
    he.add_argument(
        "--noise",
        nargs=2,
        type=float,
        metavar=("ROT_DEG", "TRANS"),
        help="sensor noise 1-sigma (deg, length); default: estimated from the residuals",
    )
    he.add_argument(
        "--align",
        action="store_true",
        help="the files are unsynchronised time-stamped streams: estimate the time offset and "
        "interpolate the robot stream at the sensor's stamps",
    )
    he.add_argument("--max-poses", type=int, default=None, help="use this many well-spread poses")
    he.add_argument("--plot", metavar="PNG", help="write a plot of the per-pose residuals")
    _common(he)
    from ._calibrate_images import add_image_options  # --images DIR --target SPEC --camera FILE

    add_image_options(he)
    from ._bag import add_hand_eye_bag_options  # --bag, --robot-frames, --sensor-frames, ...

    add_hand_eye_bag_options(he)
    he.set_defaults(run=run_hand_eye)
    from ._calibrate_cells import add_cell_parsers  # robot-world (AX=YB), axbycz (AXB=YCZ)

    add_cell_parsers(sub)

    pts_help = "CSV of points x,y,z (header optional), all in one frame"
    same_frame = (
        "\nThe points are all in one frame F (e.g. the tracker's or the robot base's); the result\n"
        "is in F, in the files' length unit (--unit names it), with 1-sigma."
    )

    def geometry_parser(name, summary, frames):
        return sub.add_parser(
            name,
            help=summary,
            formatter_class=argparse.RawDescriptionHelpFormatter,
            description=summary[0].upper() + summary[1:] + ".\n" + frames,
        )

    plane = geometry_parser(
        "plane",
        "plane through measured points (ODR) with covariance",
        "Point on the plane (the centroid) and unit normal (towards F's origin), in F."
        + same_frame,
    )
    plane.add_argument("--points", required=True, help=pts_help)
    _common(plane)
    plane.set_defaults(run=_geometry_runner("plane"))
    cyl = geometry_parser(
        "cylinder",
        "cylinder through measured points (quadric start, LM refinement)",
        "Axis point (the one nearest the points' centroid), unit axis and radius, in F."
        + same_frame,
    )
    cyl.add_argument("--points", required=True, help=pts_help)
    cyl.add_argument("--method", choices=("lm", "quadric"), default="lm")
    _common(cyl)
    cyl.set_defaults(run=_geometry_runner("cylinder"))
    sph = geometry_parser(
        "sphere", "sphere through measured points", "Centre and radius, in F." + same_frame
    )
    sph.add_argument("--points", required=True, help=pts_help)
    _common(sph)
    sph.set_defaults(run=_geometry_runner("sphere"))
    piv = geometry_parser(
        "pivot",
        "probe tip (marker frame) and pivot point (camera frame) from tracker poses",
        "--poses holds T_cam_marker (the tool's marker seen by the tracker camera) while the tool\n"
        "pivots about its tip: R_i tip + t_i = pivot. tip is in the marker frame, pivot in the\n"
        "camera frame, in the file's length unit (--unit names it), with 1-sigma.",
    )
    piv.add_argument(
        "--poses", required=True, help="pose file of T_cam_marker while pivoting about the tip"
    )
    _common(piv)
    piv.set_defaults(run=_geometry_runner("pivot"))
    gr = geometry_parser(
        "groove",
        "tool frame from probe-tip points along its X and Y grooves",
        "The result T = T_F_tool maps tool coordinates into F: its x axis along the X groove,\n"
        "y along the Y groove (made orthogonal), z = x cross y, its origin the touched --origin\n"
        "point or, without one, where the grooves meet best. Each axis points from the origin\n"
        "towards its groove's points (without --origin: from the first to the last point of its\n"
        "file)." + same_frame,
    )
    gr.add_argument("--points-x", required=True, help="points along the X groove (CSV x,y,z)")
    gr.add_argument("--points-y", required=True, help="points along the Y groove (CSV x,y,z)")
    gr.add_argument("--origin", help="CSV with the touched origin point (first row used)")
    gr.add_argument("--method", choices=("odr", "svd"), default="odr")
    _common(gr)
    gr.set_defaults(run=_geometry_runner("groove"))


def files_unit(units, unit: str = "", what: str = "pose files") -> str:
    """The length unit of input files, from ``[(path, the file's own unit or "")]``: the caller's
    ``unit`` when given (the readers have checked every file against it), else the one unit the
    files state; files stating different units are refused (nothing is converted silently)."""
    stated = {u for _, u in units if u}
    if not unit and len(stated) > 1:
        raise ValueError(
            f"the {what} disagree on the length unit ("
            + ", ".join(f"{path}: {u}" for path, u in units if u)
            + "); convert one of them (nothing is converted silently)"
        )
    return unit or (stated.pop() if stated else "")


def noise_radians(noise):
    """``--noise ROT_DEG TRANS`` as ``(rotation_rad, translation)``, ``None`` when not given;
    refused, in the option's own units, unless both are positive and finite."""
    if noise is None:
        return None
    rot_deg, trans = (float(v) for v in noise)
    if not (np.isfinite(rot_deg) and np.isfinite(trans) and rot_deg > 0 and trans > 0):
        raise ValueError(
            f"--noise ROT_DEG TRANS: both 1-sigma must be positive (deg, length unit), got "
            f"{rot_deg:g} {trans:g}"
        )
    return float(np.radians(rot_deg)), trans


def _load_pair(args):
    """``(G, C, unit, offset, rows)``: the paired robot and sensor poses; ``rows`` the 0-based
    rows of the files (with --align or --bag: the sensor stream's samples) each pair came from,
    or ``None`` where pair i is row i of both files."""
    from .. import io

    if getattr(args, "bag", None):
        from ._bag import load_bag_streams

        robot, sensor = load_bag_streams(args)
    elif args.robot is None or args.sensor is None:
        raise ValueError("give --robot and --sensor pose files, or --bag with its frames or topics")
    else:
        robot = io.load_poses(args.robot, unit=args.unit or None)
        sensor = io.load_poses(args.sensor, unit=args.unit or None)
    unit = files_unit([(robot.source, robot.unit), (sensor.source, sensor.unit)], args.unit)
    T_cam = sensor.T
    if args.sensor_inverse:
        T_cam = np.linalg.inv(T_cam)
        sensor = io.PoseSeries(T_cam, sensor.t, sensor.unit, sensor.source)
    offset, rows = None, None
    if args.align or getattr(args, "bag", None):
        if robot.t is None or sensor.t is None:
            raise ValueError("--align needs time stamps (a leading t column) in both files")
        # A bag's streams share the ROS clock: pair at zero offset unless --align estimates one.
        aligned = io.align_streams(robot, sensor, offset=None if args.align else 0.0)
        G, C, offset = aligned.T_a, aligned.T_b, aligned.offset
        rows = np.searchsorted(sensor.t, aligned.t)  # aligned.t: the sensor's stamps kept
    else:
        G, C = robot.T, T_cam
        if len(G) != len(C):
            raise ValueError(
                f"{args.robot} has {len(G)} poses but {args.sensor} has {len(C)}: rows "
                f"must pair up "
                "(or pass --align for time-stamped streams)"
            )
    if args.max_poses is not None and args.max_poses < len(G):
        idx = np.sort(io.select_spread_poses(G, args.max_poses))
        G, C = G[idx], C[idx]
        rows = idx if rows is None else rows[idx]
    return G, C, unit, offset, rows


def result_json(result, unit: str, extra: dict | None = None, rows=None) -> dict:
    """The ``--json`` document of a calibration result (docs/io.md, 'The --json result
    document'); ``rows``: the file row of each measurement, where ``outliers`` should name those
    instead of the measurements' own indices."""
    doc = {"status": str(result.status)}
    for name, T in result.unknowns():
        doc[name] = np.asarray(T).tolist()
    doc["covariance"] = np.where(np.isfinite(result.covariance), result.covariance, None).tolist()
    doc["std"] = [float(v) if np.isfinite(v) else None for v in np.asarray(result.std)]
    doc["residual_rms_rotation_deg"] = float(np.degrees(float(result.residual_rms_rotation)))
    doc["residual_rms_translation"] = float(result.residual_rms_translation)
    doc["unit"] = unit
    doc["method"] = result.method
    doc["num_used"] = int(result.num_used)
    doc["num_rejected"] = int(result.num_rejected)
    outliers = getattr(result, "outliers", None)
    if outliers is not None and np.ndim(outliers) == 1:
        idx = np.flatnonzero(np.asarray(outliers))
        doc["outliers"] = [int(i) for i in (idx if rows is None else np.asarray(rows)[idx])]
    doc.update(extra or {})
    return doc


def _write_json(path, doc) -> None:
    with open(path, "w") as fh:
        json.dump(doc, fh, indent=2)
        fh.write("\n")


def run_hand_eye(args) -> int:
    import jaxcal as jc

    if args.images:
        from ._calibrate_images import run_hand_eye_images

        return run_hand_eye_images(args)
    from ._calibrate_cells import residual_warnings, unit_warnings

    noise = noise_radians(args.noise)
    G, C, unit, offset, rows = _load_pair(args)
    setup = args.setup.replace("-", "_")
    result = jc.hand_eye(
        G,
        C,
        setup=setup,
        method=args.method,
        robust=None if args.robust == "none" else args.robust,
        ransac=args.ransac,
        noise=noise,
        unit=unit,
    )
    print(
        f"hand-eye ({args.setup}), {len(G)} stations"
        + (f", time offset {offset * 1e3:.2f} ms" if offset is not None else "")
    )
    aligned = offset is not None
    text, line = result.summary(), result.outliers_line()
    if rows is not None and line:  # name the files' rows, not the indices among those used
        shown = np.asarray(rows)[np.flatnonzero(np.asarray(result.outliers))]
        text = text.replace(
            line,
            f"outliers: {shown.size} of {len(G)} {'paired samples' if aligned else 'poses used'} "
            f"down-weighted ({'sensor' if aligned else 'file'} rows "
            + ", ".join(f"#{i}" for i in shown[:12])
            + (", ..." if shown.size > 12 else "")
            + ", 0-based)",
        )
    print(text)
    warnings = unit_warnings(G, C, unit) + residual_warnings(
        float(result.residual_rms_rotation),
        float(result.residual_rms_translation),
        args.noise,
        unit,
        "--help; --setup? --sensor-inverse?",
    )
    for w in warnings:
        print(f"warning: {w}")
    if args.plot:
        from ..plot import plot_hand_eye_residuals

        plot_hand_eye_residuals(G, C, result, args.plot, setup=setup, unit=unit)
        print(f"residual plot: {args.plot}")
    if args.json:
        extra = {"num_stations": int(len(G)), "warnings": warnings}
        if offset is not None:
            extra["time_offset_s"] = float(offset)
        if rows is not None:  # what "outliers" and "rows" count (0-based)
            extra["rows"] = [int(i) for i in rows]
            extra["rows_of"] = (
                "the sensor stream's samples (the robot's interpolated at their stamps)"
                if aligned
                else "--robot and --sensor"
            )
        _write_json(args.json, result_json(result, unit, extra, rows))
    if str(result.status) != "ok":
        print(f"jaxcal calibrate hand-eye: {result.status}", file=sys.stderr)
        return 1
    return 0


def _geometry_runner(problem: str):
    def run(args) -> int:
        import jaxcal as jc

        from .. import io
        from ..io._posefile import read_points

        if problem == "pivot":
            poses = io.load_poses(args.poses, unit=args.unit or None)
            unit = args.unit or poses.unit  # load_poses checked that they agree
        else:
            # Point files carry their unit in a sidecar <file>.meta.json: it must agree with --unit
            # (and, without --unit, the files with each other), as for pose files.
            names = ("points", "points_x", "points_y", "origin")
            paths = [getattr(args, a) for a in names if getattr(args, a, None)]
            read = [read_points(p, unit=args.unit or None) for p in paths]
            pts = [points for points, _ in read]
            unit = files_unit(
                [(p, u) for p, (_, u) in zip(paths, read, strict=True)], args.unit, "point files"
            )
        if problem == "plane":
            fit = jc.fit_plane(pts[0], unit=unit)
            doc = {"point": fit.point, "normal": fit.normal}
        elif problem == "cylinder":
            fit = jc.fit_cylinder(pts[0], method=args.method, unit=unit)
            doc = {"point": fit.point, "axis": fit.axis, "radius": fit.radius}
        elif problem == "sphere":
            fit = jc.fit_sphere(pts[0], unit=unit)
            doc = {"center": fit.center, "radius": fit.radius}
        elif problem == "pivot":
            fit = jc.pivot_calibration(poses.T, unit=unit)
            doc = {"tip": fit.tip, "pivot": fit.pivot}
        else:
            origin = pts[2][0] if args.origin else None
            fit = jc.groove_frame(pts[0], pts[1], origin, method=args.method, unit=unit)
            doc = {"T": fit.T}
        print(fit.summary())
        if args.json:
            out = {"status": str(fit.status)}
            out.update({k: np.asarray(v).tolist() for k, v in doc.items()})
            out["covariance"] = np.where(np.isfinite(fit.covariance), fit.covariance, None).tolist()
            out["std"] = [float(v) if np.isfinite(v) else None for v in np.asarray(fit.std)]
            out["residual_rms"] = float(fit.residual_rms)
            out["unit"] = unit
            _write_json(args.json, out)
        if str(fit.status) != "ok":
            print(f"jaxcal calibrate {problem}: {fit.status}", file=sys.stderr)
            return 1
        return 0

    return run
