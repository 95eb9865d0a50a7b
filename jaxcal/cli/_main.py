"""Entry point of the ``jaxcal`` command: one parser, subcommands imported only when used (so
``jaxcal record`` starts without JAX)."""

from __future__ import annotations

import argparse
import os
import sys
import warnings

_HELP = """\
Frames and units: a pose T_a_b maps frame-b coordinates into frame a (T_base_gripper is the gripper
seen from the robot base). Lengths stay in your files' unit (say which with --unit); angles are
degrees in reports. Pose files: CSV with header x,y,z,qw,qx,qy,qz (optional leading t in seconds) or
m00..m33, or JSON {"unit": "mm", "poses": [...]}.
"""


def _calibrate_parser(sub) -> None:
    from ._calibrate import add_calibrate_parsers

    p = sub.add_parser(
        "calibrate",
        help="calibrate from pose or point files",
        description=_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    problems = p.add_subparsers(dest="problem", required=True, metavar="PROBLEM")
    add_calibrate_parsers(problems)
    from ._calibrate_kinematics import add_kinematics_parser  # robot kinematic calibration

    add_kinematics_parser(problems)
    from ._calibrate_camera import add_camera_parser  # camera intrinsics from images

    add_camera_parser(problems)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # Device commands have their own parsers and must not import JAX.
    if argv and argv[0] in ("record", "simulate", "collect"):
        from ..devices import _cli as devices_cli

        cmd = {
            "record": devices_cli.record_command,
            "simulate": devices_cli.simulate_command,
            "collect": devices_cli.collect_command,
        }[argv[0]]
        return cmd(argv[1:])
    parser = argparse.ArgumentParser(
        prog="jaxcal",
        description="Differentiable robot and sensor calibration with uncertainty.\n\n" + _HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    demo = sub.add_parser(
        "demo", help="calibrate simulated and real data; print results with 1-sigma"
    )
    demo.add_argument(
        "--plot",
        default="jaxcal_demo_residuals.png",
        help="PNG of the residuals (default: %(default)s)",
    )
    demo.add_argument("--no-real", action="store_true", help="skip the real ETH data set")
    _calibrate_parser(sub)
    from ._bag import add_bag_parser  # `jaxcal bag info`

    add_bag_parser(sub)
    sweep = sub.add_parser("sweep", help="Monte-Carlo noise sweep of hand-eye methods, with a plot")
    sweep.add_argument("--trials", type=int, default=500)
    sweep.add_argument("--poses", type=int, default=15)
    sweep.add_argument("--levels", type=int, default=5, help="number of noise levels")
    sweep.add_argument("--max-rotation-noise-deg", type=float, default=0.2)
    sweep.add_argument("--max-translation-noise", type=float, default=1.0, help="mm")
    sweep.add_argument("--methods", default="lm,tsai,park")
    sweep.add_argument("--plot", default="jaxcal_sweep.png")
    sweep.add_argument("--seed", type=int, default=0)
    sub.add_parser(
        "record", help="record a device stream (see: jaxcal record --help)", add_help=False
    )
    sub.add_parser(
        "simulate",
        help="serve a simulated device on a pty (see: jaxcal simulate --help)",
        add_help=False,
    )
    sub.add_parser(
        "collect",
        help="pair recorded streams into pose/point files (see: jaxcal collect --help)",
        add_help=False,
    )
    bench = sub.add_parser("bench", help="run the benchmarks in bench/")
    bench.add_argument("names", nargs="*", help="bench modules to run (default: all)")
    args = parser.parse_args(argv)
    with warnings.catch_warnings():  # the library's warnings as one line each, not with source
        warnings.showwarning = _show_warning
        return _run(args)


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr if file is None else file)


def _run(args) -> int:
    try:
        if args.command == "demo":
            from ._demo import run_demo

            return run_demo(plot=args.plot, real=not args.no_real)
        if args.command in ("calibrate", "bag"):
            return args.run(args)
        if args.command == "sweep":
            from ._sweep import run_sweep

            return run_sweep(args)
        if args.command == "bench":
            from ._bench import run_bench

            return run_bench(args.names)
    except ValueError as exc:
        print(f"jaxcal {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # stdout closed early (| head): stop quietly, no traceback
        # (Python's documented recipe: the interpreter's last flush of stdout would fail again.)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except OSError as exc:  # a path the user gave: missing, a directory, unreadable, disk full
        where = f"{exc.filename}: " if exc.filename is not None else ""
        print(f"jaxcal {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
