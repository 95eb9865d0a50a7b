"""``jaxcal calibrate robot-world`` (A_i X = Y B_i) and ``jaxcal calibrate axbycz`` (A_i X B_i = Y
C_i Z): pose files in, every unknown with its 1-sigma out (``--json`` too), the same report as
``hand-eye``.

Nothing here imports JAX at module level, so ``--help`` answers at once.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from ._calibrate import _common, _write_json, files_unit, noise_radians, result_json

METHODS_ROBOT_WORLD = ("lm", "shah", "li")
METHODS_AXBYCZ = ("lm", "two_step", "kronecker")

#: What X and Y are in each robot-world setup
#: (docs/conventions.md: ``T_a_b`` = frame b seen from a).
ROBOT_WORLD_FRAMES = {
    "eye_in_hand": {"X": "T_gripper_cam", "Y": "T_base_world"},
    "eye_to_hand": {"X": "T_base_cam", "Y": "T_gripper_world"},
}
#: What X, Y and Z are in a two-robot cell.
AXBYCZ_FRAMES = {"X": "T_flange1_sensor", "Y": "T_base1_base2", "Z": "T_flange2_marker"}

# Warning thresholds. The condition number is that of J^T J scaled to unit diagonal (unit-free);
# result.summary() already warns above 1e8.
_COND_WARN = 1e4
_RESIDUAL_RATIO_WARN = 2.0  # residual RMS over what the stated --noise predicts
# without --noise: a camera/tracker fit this bad means mismatched frames
_ROTATION_RMS_WARN_DEG = 1.0
_FEW_REDUNDANCY = 30  # 6N - p below this: the noise estimate (and so every 1-sigma) is itself rough

_FRAMES_HELP = """\
Frames: T_a_b maps frame-b coordinates into frame a (frame b seen from a). Row i of every file is
the same measurement. Lengths stay in the files' unit (--unit names it); angles are degrees in the
report.
"""


def add_cell_parsers(sub) -> None:
    """Register ``robot-world`` and ``axbycz`` on the ``jaxcal calibrate`` subparsers."""
    rw = sub.add_parser(
        "robot-world",
        help="AX=YB robot-world / hand-eye: camera on the robot and target pose, from pose files",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "Robot-world / hand-eye calibration, A_i X = Y B_i, solving for the camera "
            "on the robot AND the\n"
            'calibration target ("world") in the robot base at once, one residual per station.\n'
            "--robot holds T_base_gripper (the gripper in the robot base, from forward "
            "kinematics);\n"
            "--sensor holds T_cam_world (the target the camera sees; OpenCV's R/t_world2cam).\n"
            "eye-in-hand (camera on the gripper, target fixed): X = T_gripper_cam, Y = "
            "T_base_world,\n"
            "  T_base_gripper_i X = Y T_world_cam_i.\n"
            "eye-to-hand (camera fixed, target on the gripper): X = T_base_cam, Y = "
            "T_gripper_world.\n"
            "Methods: lm (maximum likelihood for camera noise, default), shah, li "
            "(closed forms as in\n"
            "OpenCV's calibrateRobotWorldHandEye; li depends on the length unit).\n\n"
            + _FRAMES_HELP
        ),
    )
    rw.add_argument("--robot", required=True, help="pose file of T_base_gripper")
    rw.add_argument(
        "--sensor", required=True, help="pose file of T_cam_world (target in the camera frame)"
    )
    rw.add_argument(
        "--sensor-inverse",
        action="store_true",
        help="the sensor file holds T_world_cam (camera in the target frame); invert it",
    )
    rw.add_argument("--setup", choices=("eye-in-hand", "eye-to-hand"), default="eye-in-hand")
    rw.add_argument("--method", choices=METHODS_ROBOT_WORLD, default="lm")
    _noise_arg(rw, "camera")
    rw.add_argument(
        "--plot", metavar="PNG", help="write a plot of the per-station residuals and the 1-sigma"
    )
    _common(rw)
    rw.set_defaults(run=run_robot_world)

    ab = sub.add_parser(
        "axbycz",
        help="AXB=YCZ two-robot cell: sensor on robot 1, marker on robot 2, from pose files",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "Multi-robot cell calibration, A_i X B_i = Y C_i Z (both sides are T_base1_marker).\n"
            "--A holds T_base1_flange1 (robot 1's flange in its base, forward kinematics);\n"
            "--B holds T_sensor_marker (what the sensor on robot 1 measures of the "
            "marker on robot 2);\n"
            "--C holds T_base2_flange2 (robot 2's flange in its base).\n"
            "Unknowns: X = T_flange1_sensor, Y = T_base1_base2, Z = T_flange2_marker.\n"
            "Both robots must move, each rotating about several axes; a robot that never "
            "moves is refused.\n"
            "Methods: lm (joint least squares over X, Y, Z, default), two_step (needs >= "
            "3 measurements\n"
            "with robot 1 held still and >= 3 with robot 2 held still), kronecker "
            "(linear, >= 10).\n\n" + _FRAMES_HELP
        ),
    )
    ab.add_argument(
        "--A", dest="A", required=True, metavar="A.csv", help="pose file of T_base1_flange1"
    )
    ab.add_argument(
        "--B", dest="B", required=True, metavar="B.csv", help="pose file of T_sensor_marker"
    )
    ab.add_argument(
        "--C", dest="C", required=True, metavar="C.csv", help="pose file of T_base2_flange2"
    )
    ab.add_argument("--method", choices=METHODS_AXBYCZ, default="lm")
    ab.add_argument(
        "--init",
        choices=("auto", "groups", "kronecker"),
        default="auto",
        help="start of lm: held-still groups, the Kronecker form, or whichever fits better",
    )
    _noise_arg(ab, "sensor (B)")
    ab.add_argument(
        "--plot",
        metavar="PNG",
        help="write a plot of the per-measurement residuals and the 1-sigma",
    )
    _common(ab)
    ab.set_defaults(run=run_axbycz)


def _noise_arg(p, what: str) -> None:
    p.add_argument(
        "--noise",
        nargs=2,
        type=float,
        metavar=("ROT_DEG", "TRANS"),
        help=f"{what} noise 1-sigma per component (deg, length unit); default: estimated from "
        f"the residuals",
    )


def load_pose_files(files: dict[str, str], unit: str = ""):
    """Read pose files that pair up row by row.

    Args:
        files: ``{role: path}``, e.g. ``{"--robot": "robot.csv", "--sensor": "cam.json"}``.
        unit: the length unit the caller names (``""``: take the files' own).

    Returns:
        ``({role: (N, 4, 4) array}, unit)``.

    Raises:
        ValueError: a file cannot be read (file, line and column named), the files disagree on their
            unit or on the number of rows.
    """
    from .. import io

    series = {role: io.load_poses(path, unit=unit or None) for role, path in files.items()}
    unit = files_unit([(files[r], s.unit) for r, s in series.items()], unit)
    counts = {role: len(s) for role, s in series.items()}
    if len(set(counts.values())) > 1:
        raise ValueError(
            "rows must pair up, but "
            + ", ".join(f"{files[r]} ({r}) has {n}" for r, n in counts.items())
            + " poses"
        )
    return {role: s.T for role, s in series.items()}, unit


def pose_distance(T_pred, T_meas):
    """Rotation angle (rad) of ``R_meas^T R_pred`` and distance ``|t_pred - t_meas|`` per pose, for
    ``(N, 4, 4)`` stacks (numpy only: no compilation in the command's report)."""
    T_pred, T_meas = np.asarray(T_pred, float), np.asarray(T_meas, float)
    dR = np.swapaxes(T_meas[:, :3, :3], -1, -2) @ T_pred[:, :3, :3]
    vee = np.stack(
        [dR[:, 2, 1] - dR[:, 1, 2], dR[:, 0, 2] - dR[:, 2, 0], dR[:, 1, 0] - dR[:, 0, 1]], -1
    )
    # atan2 of sin and cos: accurate at small angles and near a half turn alike.
    ang = np.arctan2(
        0.5 * np.linalg.norm(vee, axis=-1), 0.5 * (np.trace(dR, axis1=-2, axis2=-1) - 1.0)
    )
    return ang, np.linalg.norm(T_pred[:, :3, 3] - T_meas[:, :3, 3], axis=-1)


def robot_world_residuals(T_base_gripper, T_cam_world, X, Y, setup: str = "eye_in_hand"):
    """Per-station residuals of a robot-world solution: rotation angle (rad) and translation
    distance between each measured ``T_cam_world`` and the predicted ``X^-1 G_i^-1 Y`` (``G =
    T_base_gripper``, or its inverse for eye-to-hand). Returns two ``(N,)`` arrays."""
    G = np.asarray(T_base_gripper, float)
    if setup == "eye_to_hand":
        G = np.linalg.inv(G)
    pred = np.linalg.inv(np.asarray(X, float)) @ np.linalg.inv(G) @ np.asarray(Y, float)
    return pose_distance(pred, T_cam_world)


def axbycz_residuals(A, B, C, X, Y, Z):
    """Per-measurement residuals of an AXB=YCZ solution: rotation angle (rad) and translation
    distance between each measured ``B_i`` and the predicted ``X^-1 A_i^-1 Y C_i Z``. Returns two
    ``(N,)`` arrays."""
    X, Y, Z = (np.asarray(T, float) for T in (X, Y, Z))
    pred = np.linalg.inv(X) @ np.linalg.inv(np.asarray(A, float)) @ Y @ np.asarray(C, float) @ Z
    return pose_distance(pred, B)


def cell_warnings(
    result, residuals, noise_deg=None, unit: str = "", frames_hint: str = "--help"
) -> list[str]:
    """Advice on a result beyond what ``result.summary()`` says: weak conditioning (naming the worst
    determined coordinate), residuals too large for the stated or a plausible noise, and too little
    redundancy for the estimated 1-sigma to be trusted.

    Args:
        result: a single-problem :class:`CalibrationResult`.
        residuals: ``(angle_rad (N,), distance (N,))`` per measurement.
        noise_deg: the ``--noise`` given (deg, length), or ``None``.
        unit: length unit for the messages. frames_hint: where the advice on frames points the user.
    """
    out = []
    u = unit or "length units"
    std = np.asarray(result.std)
    n = len(residuals[0])
    cond = float(result.condition)
    if np.isfinite(cond) and _COND_WARN < cond <= 1e8:
        names = [
            f"{name} {kind}{ax}"
            for name, _ in result.unknowns()
            for kind in ("rot ", "")
            for ax in "xyz"
        ]
        scaled = np.where(np.arange(std.size) % 6 < 3, np.degrees(std), std)
        k = int(np.nanargmax(np.where(np.isfinite(scaled), scaled, -np.inf)))
        worst = f"{names[k]} ({scaled[k]:.3g} {'deg' if k % 6 < 3 else u})"
        out.append(
            f"weakly conditioned (condition {cond:.3g}): least determined is {worst}; add "
            f"measurements with "
            "large rotations about different axes"
        )
    rot_rms = float(np.sqrt(np.mean(residuals[0] ** 2)))
    trans_rms = float(np.sqrt(np.mean(residuals[1] ** 2)))
    out += residual_warnings(rot_rms, trans_rms, noise_deg, unit, frames_hint)
    redundancy = 6 * n - std.size
    if noise_deg is None and redundancy < _FEW_REDUNDANCY:
        out.append(
            f"only {n} measurements ({redundancy} residual degrees of freedom): the "
            f"1-sigma rest on a rough "
            "noise estimate; record more, or give --noise"
        )
    return out


def residual_warnings(
    rot_rms: float, trans_rms: float, noise_deg=None, unit: str = "", frames_hint: str = "--help"
) -> list[str]:
    """Advice on residuals too large for the stated ``--noise`` (deg, length) or, without it, a
    rotation residual RMS (rad) too large for a camera or tracker (mismatched frames)."""
    out = []
    u = unit or "length units"
    if noise_deg is not None:
        # Angle / distance RMS of a 3-vector with per-component sigma is sqrt(3) sigma.
        for what, rms, sigma, shown in (
            ("rotation", rot_rms, np.radians(noise_deg[0]), f"{np.degrees(rot_rms):.3g} deg"),
            ("translation", trans_rms, noise_deg[1], f"{trans_rms:.3g} {u}"),
        ):
            if sigma > 0 and rms > _RESIDUAL_RATIO_WARN * np.sqrt(3.0) * sigma:
                out.append(
                    f"{what} residual RMS {shown} is {rms / (np.sqrt(3.0) * sigma):.1f}x "
                    f"what --noise predicts: "
                    f"the 1-sigma are too small. Check the frames ({frames_hint}), the row pairing "
                    "and the unit, or give the real noise"
                )
    elif np.degrees(rot_rms) > _ROTATION_RMS_WARN_DEG:
        out.append(
            f"rotation residual RMS {np.degrees(rot_rms):.3g} deg is large for a camera "
            f"or tracker: check the "
            f"frames ({frames_hint}) and that row i of every file is the same measurement"
        )
    return out


# Median |t| of the robot poses over the sensor's (or its inverse) beyond which the files are taken
# to be in different length units: both are distances across a cell (robot reach, camera or tracker
# to target), rarely 10x apart; m against mm is 1000x.
_UNIT_RATIO_WARN = 100.0


def unit_warnings(T_robot, T_sensor, unit: str = "") -> list[str]:
    """Advice when the robot's and the sensor's translations differ by more than
    :data:`_UNIT_RATIO_WARN` in median length: most likely one file in m and the other in mm (a
    file without a stated unit cannot be checked otherwise; the rotation residual does not show
    it)."""
    a = float(np.median(np.linalg.norm(np.asarray(T_robot)[..., :3, 3], axis=-1)))
    b = float(np.median(np.linalg.norm(np.asarray(T_sensor)[..., :3, 3], axis=-1)))
    if not (a > 0 and b > 0 and np.isfinite(a) and np.isfinite(b)):
        return []
    ratio = max(a / b, b / a)
    if ratio <= _UNIT_RATIO_WARN:
        return []
    big, small = ("robot", "sensor") if a > b else ("sensor", "robot")
    return [
        f"the {big} translations are {ratio:.0f}x the {small}'s (median |t| {max(a, b):.4g} "
        f"against {min(a, b):.4g}{' ' + unit if unit else ''}): are both files in the same "
        "length unit? State each file's unit (a unit column or sidecar, docs/io.md) or convert one"
    ]


def _noise(args):
    return noise_radians(args.noise)


def report(
    args,
    result,
    command: str,
    header: str,
    frames: dict,
    residuals,
    unit: str,
    extra: dict,
    frames_hint: str = "--help",
) -> int:
    """Print the result table with frame names and warnings, write ``--plot`` and ``--json``, and
    return the exit code (1 unless the status is ok)."""
    print(header)
    print("unknowns: " + ", ".join(f"{k} = {v}" for k, v in frames.items()))
    print(result.summary())
    warnings = cell_warnings(result, residuals, args.noise, unit, frames_hint)
    for w in warnings:
        print(f"warning: {w}")
    if args.plot:
        from ..plot import plot_calibration

        plot_calibration(
            result,
            args.plot,
            residuals=residuals,
            unit=unit,
            title=f"{command} ({result.method}): "
            + ", ".join(f"{k} = {v}" for k, v in frames.items()),
        )
        print(f"plot: {args.plot}")
    if args.json:
        doc = {
            "frames": frames,
            "num_measurements": int(len(residuals[0])),
            "rank": int(result.rank),
            "condition": float(result.condition),
            "noise": None
            if args.noise is None
            else {"rotation_deg": args.noise[0], "translation": args.noise[1]},
            "residuals_rotation_deg": np.degrees(residuals[0]).tolist(),
            "residuals_translation": np.asarray(residuals[1]).tolist(),
            "warnings": warnings,
        }
        doc.update(extra)
        _write_json(args.json, result_json(result, unit, doc))
    if str(result.status) != "ok":
        print(f"jaxcal calibrate {command}: {result.status}", file=sys.stderr)
        return 1
    return 0


def run_robot_world(args) -> int:
    """``jaxcal calibrate robot-world``: ``jc.robot_world_hand_eye`` on two pose files."""
    import jaxcal as jc

    poses, unit = load_pose_files({"--robot": args.robot, "--sensor": args.sensor}, args.unit)
    G, C = poses["--robot"], poses["--sensor"]
    if args.sensor_inverse:
        C = np.linalg.inv(C)
    setup = args.setup.replace("-", "_")
    result = jc.robot_world_hand_eye(
        G, C, setup=setup, method=args.method, noise=_noise(args), unit=unit
    )
    residuals = robot_world_residuals(G, C, result.X, result.Y, setup)
    return report(
        args,
        result,
        "robot-world",
        f"robot-world ({args.setup}), {len(G)} stations",
        ROBOT_WORLD_FRAMES[setup],
        residuals,
        unit,
        {"setup": args.setup},
        "--help; --sensor-inverse? --setup?",
    )


def run_axbycz(args) -> int:
    """``jaxcal calibrate axbycz``: ``jc.solve_axbycz`` on three pose files."""
    import jaxcal as jc

    poses, unit = load_pose_files({"--A": args.A, "--B": args.B, "--C": args.C}, args.unit)
    A, B, C = poses["--A"], poses["--B"], poses["--C"]
    result = jc.solve_axbycz(
        A, B, C, method=args.method, init=args.init, noise=_noise(args), unit=unit
    )
    residuals = axbycz_residuals(A, B, C, result.X, result.Y, result.Z)
    return report(
        args,
        result,
        "axbycz",
        f"axbycz (two-robot cell), {len(A)} measurements",
        AXBYCZ_FRAMES,
        residuals,
        unit,
        {},
        "--help: which file is A, B and C?",
    )
