"""``jaxcal calibrate <problem>``: pose/point files in, a result with 1-sigma out (``--json`` too)."""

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
        help="AX=XB hand-eye from robot and sensor pose files",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "Hand-eye calibration. --robot holds T_base_gripper (the gripper in the robot base, from\n"
            "forward kinematics); --sensor holds T_cam_target (the target seen by the camera). Row i of\n"
            "both files is the same station, unless --align pairs two time-stamped streams.\n"
            "eye-in-hand: camera on the gripper, X = T_gripper_cam.  eye-to-hand: camera fixed,\n"
            "target on the gripper, X = T_base_cam."
        ),
    )
    he.add_argument("--robot", required=True, help="pose file of T_base_gripper")
    he.add_argument("--sensor", required=True, help="pose file of T_cam_target")
    he.add_argument("--sensor-inverse", action="store_true",
                    help="the sensor file holds T_target_cam (camera in the target frame); invert it")
    he.add_argument("--setup", choices=("eye-in-hand", "eye-to-hand"), default="eye-in-hand")
    he.add_argument("--method", choices=_METHODS_AXXB, default="lm")
    he.add_argument("--robust", choices=("huber", "cauchy"), default=None)
    he.add_argument("--ransac", action="store_true", help="reject outlier poses by RANSAC")
    he.add_argument("--noise", nargs=2, type=float, metavar=("ROT_DEG", "TRANS"),
                    help="sensor noise 1-sigma (deg, length); default: estimated from the residuals")
    he.add_argument("--align", action="store_true",
                    help="the files are unsynchronised time-stamped streams: estimate the time offset and "
                         "interpolate the robot stream at the sensor's stamps")
    he.add_argument("--max-poses", type=int, default=None, help="use this many well-spread poses")
    he.add_argument("--plot", metavar="PNG", help="write a plot of the per-pose residuals")
    _common(he)
    he.set_defaults(run=run_hand_eye)


def _load_pair(args):
    from .. import io

    robot = io.load_poses(args.robot, unit=args.unit or None)
    sensor = io.load_poses(args.sensor, unit=args.unit or None)
    unit = args.unit or robot.unit or sensor.unit
    T_cam = sensor.T
    if args.sensor_inverse:
        T_cam = np.linalg.inv(T_cam)
        sensor = io.PoseSeries(T_cam, sensor.t, sensor.unit, sensor.source)
    offset = None
    if args.align:
        if robot.t is None or sensor.t is None:
            raise ValueError("--align needs time stamps (a leading t column) in both files")
        aligned = io.align_streams(robot, sensor)
        G, C, offset = aligned.T_a, aligned.T_b, aligned.offset
    else:
        G, C = robot.T, T_cam
        if len(G) != len(C):
            raise ValueError(
                f"{args.robot} has {len(G)} poses but {args.sensor} has {len(C)}: rows must pair up "
                "(or pass --align for time-stamped streams)"
            )
    if args.max_poses is not None and args.max_poses < len(G):
        idx = np.sort(io.select_spread_poses(G, args.max_poses))
        G, C = G[idx], C[idx]
    return G, C, unit, offset


def result_json(result, unit: str, extra: dict | None = None) -> dict:
    """The DESIGN.md ``--json`` document of a calibration result."""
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
    doc.update(extra or {})
    return doc


def _write_json(path, doc) -> None:
    with open(path, "w") as fh:
        json.dump(doc, fh, indent=2)
        fh.write("\n")


def run_hand_eye(args) -> int:
    import jaxcal as jc

    G, C, unit, offset = _load_pair(args)
    setup = args.setup.replace("-", "_")
    noise = None if args.noise is None else (np.radians(args.noise[0]), args.noise[1])
    result = jc.hand_eye(G, C, setup=setup, method=args.method, robust=args.robust, ransac=args.ransac,
                         noise=noise, unit=unit)
    print(f"hand-eye ({args.setup}), {len(G)} stations" + (f", time offset {offset * 1e3:.2f} ms" if offset is not None else ""))
    print(result.summary())
    if args.plot:
        from ._plots import plot_hand_eye_residuals

        plot_hand_eye_residuals(G, C, result, args.plot, setup=setup, unit=unit)
        print(f"residual plot: {args.plot}")
    if args.json:
        extra = {"num_stations": int(len(G))}
        if offset is not None:
            extra["time_offset_s"] = float(offset)
        _write_json(args.json, result_json(result, unit, extra))
    if str(result.status) != "ok":
        print(f"jaxcal calibrate hand-eye: {result.status}", file=sys.stderr)
        return 1
    return 0
