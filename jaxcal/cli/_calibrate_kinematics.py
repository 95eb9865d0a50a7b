"""``jaxcal calibrate kinematics``: a robot's joint readings and tracker (or camera) measurements
in, the identified kinematic parameters with 1-sigma, the fixed ones and why, and before/after
residuals out (``--json`` too).

Nothing here imports JAX at module level, so ``--help`` answers at once.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ._calibrate import _common, _write_json

_HELP = """\
Robot kinematic calibration (absolute accuracy): identify joint offsets and link-parameter errors of
the robot's model together with the tracker's pose in the robot base and the tool on the flange.
--model   a preset (puma560, ur5e, ur10e, iiwa7, iiwa14, panda) or a URDF file (base and tip link:
          --base-link/--tip-link, default the chain's root and only leaf);
--joints  CSV of joint readings, one configuration per row, one column per joint (header optional;
          radians, or --degrees);
--measurements  row i measured at configuration i: with --kind pose a pose file of T_tracker_tool
          (x,y,z,qw,qx,qy,qz or m00..m33), with --kind point a CSV x,y,z of the reflector position;
--camera  instead of --measurements: a pose file of T_cam_target, calibrated jointly with hand-eye
          (--setup eye_in_hand: X = T_flange_cam, Y = T_base_target; eye_to_hand: X = T_base_cam,
          Y = T_flange_target).
Lengths stay in the files' unit (--unit, which the model's lengths are scaled to); angles are
degrees in the report. Parameters the data cannot determine are fixed at nominal and listed with
the reason.
"""


def add_kinematics_parser(sub) -> None:
    """Register ``kinematics`` on the ``jaxcal calibrate`` subparsers."""
    p = sub.add_parser(
        "kinematics",
        help="robot kinematic calibration (DH/POE) from joints + tracker/camera",
        description=_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--model", required=True, help="preset name or URDF file")
    p.add_argument("--base-link", help="URDF base link")
    p.add_argument("--tip-link", help="URDF tip (flange) link")
    p.add_argument(
        "--hayati",
        action="store_true",
        help="use Hayati's beta on links joining parallel axes (presets)",
    )
    p.add_argument(
        "--joints", required=True, help="CSV of joint readings (N rows, one column per joint)"
    )
    p.add_argument("--degrees", action="store_true", help="the joint file is in degrees")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument(
        "--measurements", help="pose file of T_tracker_tool (--kind pose) or points x,y,z"
    )
    g.add_argument("--camera", help="pose file of T_cam_target: joint kinematic + hand-eye")
    p.add_argument("--kind", choices=("pose", "point"), default="pose")
    p.add_argument(
        "--setup",
        choices=("eye_in_hand", "eye_to_hand", "eye-in-hand", "eye-to-hand"),
        default="eye_in_hand",
    )
    p.add_argument(
        "--noise",
        nargs="+",
        type=float,
        metavar="SIGMA",
        help="measurement 1-sigma: ROT_DEG LENGTH for poses, LENGTH for points "
        "(default: estimated from the residuals)",
    )
    p.add_argument(
        "--plot",
        metavar="PNG",
        help="write the per-configuration position residuals, nominal vs calibrated",
    )
    p.add_argument(
        "--fix", default="", help="comma-separated parameters to hold at nominal (e.g. a2,d4)"
    )
    _common(p, unit_help="length unit of the files (mm or m; default mm for presets)")
    p.set_defaults(run=run_kinematics)


def load_joints(path) -> np.ndarray:
    """Joint readings ``(N, n)`` from a CSV (header optional); errors name the file, line,
    column."""
    from ..io._posefile import _csv_rows  # UTF-8 (BOM or not); blank lines and # comments out

    path = Path(path)
    rows = _csv_rows(path)
    if rows:
        try:
            float(rows[0][1][0])
        except ValueError:
            rows = rows[1:]  # header
    if not rows:
        raise ValueError(f"{path}: no joint readings in file")
    width = len(rows[0][1])
    out = []
    for line, r in rows:
        if len(r) != width:
            raise ValueError(f"{path}:{line}: {len(r)} columns, the first row has {width}")
        vals = []
        for c, text in enumerate(r):
            try:
                v = float(text)
            except ValueError:
                raise ValueError(
                    f"{path}:{line}: column {c + 1}: not a number: {text.strip()!r}"
                ) from None
            if not np.isfinite(v):
                raise ValueError(f"{path}:{line}: column {c + 1}: not finite: {text.strip()!r}")
            vals.append(v)
        out.append(vals)
    return np.asarray(out)


def _model(args, unit):
    import jaxcal as jc

    K = jc.kinematics
    if args.model.lower() in K.ROBOTS:
        if unit not in ("m", "mm"):
            raise ValueError(f"--unit must be m or mm for a preset, got {unit!r}")
        return K.robot(args.model, unit=unit, hayati=args.hayati)
    if not Path(args.model).exists():
        raise ValueError(
            f"--model: {args.model!r} is neither a preset ({', '.join(K.ROBOTS)}) nor a file"
        )
    return K.from_urdf(
        args.model, args.base_link, args.tip_link, unit=unit if unit in ("m", "mm") else "m"
    )


def load_measurements(args):
    """``(path, data, unit)``: the measurement (or camera) file, its poses ``(N, 4, 4)`` or points
    ``(N, 3)``, and the length unit: ``--unit``, else the file's own (a JSON ``unit``, a CSV's
    sidecar), else mm. The model's lengths are scaled to it (a file in m read as mm once gave a
    wrong model silently)."""
    from .. import io
    from ..io._posefile import read_points

    if args.camera or args.kind == "pose":
        path = args.camera or args.measurements
        series = io.load_poses(path, unit=args.unit or None)
        data, file_unit = series.T, series.unit
    else:
        path = args.measurements
        data, file_unit = read_points(path, unit=args.unit or None)
    return path, data, args.unit or file_unit or "mm"


def run_kinematics(args) -> int:
    import jaxcal as jc

    path, data, unit = load_measurements(args)
    model = _model(args, unit)
    q = load_joints(args.joints)
    if args.degrees:
        q = np.deg2rad(q)
    if q.shape[1] != model.n_joints:
        raise ValueError(
            f"{args.joints}: {q.shape[1]} joint columns, but the model "
            f"{model.name or args.model} has {model.n_joints} joints"
        )
    fixed = [s.strip() for s in args.fix.split(",") if s.strip()] or None
    noise = args.noise
    _check_rows(path, len(data), len(q), args.joints)
    if args.camera:
        sigma = None if noise is None else _pose_sigma(noise)
        res = jc.kinematic_hand_eye(
            model, q, data, setup=args.setup.replace("-", "_"), sigma=sigma, fixed=fixed
        )
        r = res.calibration
    else:
        meas = data
        if args.kind == "pose":
            sigma = None if noise is None else _pose_sigma(noise)
        else:
            if noise is not None and len(noise) != 1:
                raise ValueError("--noise takes one LENGTH for point data")
            sigma = None if noise is None else noise[0]
        res = r = jc.calibrate_kinematics(
            model, q, meas, kind=args.kind, sigma=sigma, fixed=fixed, unit=unit
        )
    print(res.summary())
    if args.plot:
        if args.camera:
            print(
                "--plot: residual plots are drawn for tracker data (--measurements) only",
                file=sys.stderr,
            )
        else:
            from ..plot import plot_kinematic_residuals

            plot_kinematic_residuals(args.plot, r, model, q, meas, unit)
    if args.json:
        _write_json(args.json, result_doc(res, r, unit))
    return 0 if r.status == "ok" else 1


def _pose_sigma(noise):
    if len(noise) != 2:
        raise ValueError("--noise takes ROT_DEG LENGTH for pose data")
    return (np.deg2rad(noise[0]), noise[1])


def _check_rows(path, n_meas, n_q, joints):
    if n_meas != n_q:
        raise ValueError(f"{path}: {n_meas} measurements, but {joints} has {n_q} configurations")


def result_doc(res, r, unit) -> dict:
    """The JSON document of a kinematic calibration (the hand-eye --json keys plus the parameters;
    docs/io.md)."""
    from ..kinematics._calibrate import _named_values

    doc = {
        "status": str(r.status),
        "unit": unit,
        "model": r.model.name,
        "convention": r.model.convention,
        "names": list(r.names),
        "values": [float(v) for v in _named_values(r)],
        "std": [float(v) for v in np.asarray(r.std)],
        "covariance": np.asarray(r.covariance).tolist(),
        "fixed": r.fixed,
        "observability": r.observability,
        "base": np.asarray(r.base).tolist(),
        "tool": np.asarray(r.tool).tolist(),
        "residual_rms_translation_before": float(r.rms_before[0]),
        "residual_rms_translation": float(r.rms_after[0]),
        "residual_rms_rotation_deg_before": float(np.rad2deg(r.rms_before[1])),
        "residual_rms_rotation_deg": float(np.rad2deg(r.rms_after[1])),
        "links": np.asarray(r.model.links).tolist(),
    }
    if hasattr(res, "X"):
        doc["X"] = np.asarray(res.X).tolist()
        doc["Y"] = np.asarray(res.Y).tolist()
        doc["setup"] = res.setup
    return doc


if __name__ == "__main__":  # pragma: no cover
    sys.exit(1)
