"""``jaxcal simulate`` and ``jaxcal record``: argument parsing and the foreground loops."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable

from ._record import record
from ._recorder import Recorder
from ._transport import DeviceError

__all__ = ["simulate_command", "record_command", "collect_command"]

DEVICES = ("ild1700", "polaris", "robot")


def _run_parser(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.Namespace | int:
    try:
        return parser.parse_args(argv)
    except SystemExit as e:  # --help or a usage error: report the exit code instead of exiting
        return int(e.code or 0)


def _on_stop_signals(callback: Callable[[], None]) -> Callable[[], None]:
    """Call ``callback`` on SIGINT/SIGTERM (main thread only); returns a function undoing it."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in old:
        signal.signal(s, lambda *_: callback())

    def restore() -> None:
        for s, h in old.items():
            signal.signal(s, h)

    return restore


def simulate_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="jaxcal simulate",
        description="Serve a simulated device on a pseudo-terminal (prints its path) until Ctrl-C.",
    )
    p.add_argument("device", choices=DEVICES)
    p.add_argument("--link", help="path of the symbolic link to create (default: a temporary one)")
    p.add_argument(
        "--duration", type=float, default=None, metavar="SECONDS", help="stop after this long"
    )
    p.add_argument(
        "--rate", type=float, default=None, help="readings or poses per second (ild1700, robot)"
    )
    p.add_argument(
        "--split", type=float, default=0.0, metavar="P", help="probability a frame is split"
    )
    p.add_argument(
        "--garbage",
        type=float,
        default=0.0,
        metavar="P",
        help="probability of noise before a frame",
    )
    p.add_argument(
        "--corrupt", type=float, default=0.0, metavar="P", help="probability of a bad checksum"
    )
    p.add_argument(
        "--stall",
        type=float,
        default=0.0,
        metavar="P",
        help="probability of a stall before a frame",
    )
    p.add_argument("--stall-seconds", type=float, default=0.3)
    p.add_argument(
        "--disconnect-after",
        type=float,
        default=None,
        metavar="SECONDS",
        help="pull the cable this long after each connection starts",
    )
    p.add_argument("--disconnects", type=int, default=1, help="how many times to disconnect")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault injection")
    p.add_argument(
        "--stations",
        type=int,
        default=0,
        metavar="N",
        help="tour N stations of a jaxcal.sim eye-to-hand problem (imports JAX) instead of a "
        "curve; "
        "run every simulator of one cell with the same --stations and --scene-seed",
    )
    p.add_argument(
        "--scene-seed",
        type=int,
        default=0,
        metavar="K",
        help="jax.random key of the station problem",
    )
    p.add_argument(
        "--dwell", type=float, default=2.0, metavar="SECONDS", help="time at each station"
    )
    p.add_argument(
        "--move", type=float, default=1.0, metavar="SECONDS", help="time between stations"
    )
    return p


def _scene(args: argparse.Namespace):
    from .sim import Scene

    if args.stations <= 0:
        return Scene()
    import jax  # only here: the station tour comes from jaxcal.sim

    from ..sim import hand_eye_problem

    problem = hand_eye_problem(
        jax.random.PRNGKey(args.scene_seed), args.stations, setup="eye_to_hand"
    )
    return Scene.from_hand_eye_problem(problem, dwell_s=args.dwell, move_s=args.move)


def simulate_command(argv: list[str]) -> int:
    """``jaxcal simulate ild1700|polaris|robot [options]``; returns the exit code."""
    args = _run_parser(simulate_parser(), argv)
    if isinstance(args, int):
        return args
    from .sim import Faults, ILD1700Simulator, PolarisSimulator, RobotSimulator

    faults = Faults(
        split=args.split,
        garbage=args.garbage,
        corrupt=args.corrupt,
        stall=args.stall,
        stall_s=args.stall_seconds,
        disconnect_after_s=args.disconnect_after,
        max_disconnects=args.disconnects,
        seed=args.seed,
    )
    scene = _scene(args)
    rate = {"rate_hz": args.rate} if args.rate else {}
    if args.device == "ild1700":
        sim = ILD1700Simulator(faults, path=args.link, scene=scene, **rate)
    elif args.device == "robot":
        sim = RobotSimulator(faults, path=args.link, scene=scene, **rate)
    else:
        sim = PolarisSimulator(faults, path=args.link, scene=scene)
    restore = _on_stop_signals(sim._stop.set)
    try:
        print(sim.path, flush=True)
        print(
            f"simulating {args.device} on {sim.path}; Ctrl-C to stop", file=sys.stderr, flush=True
        )
        sim.serve(args.duration)
    finally:
        sim.stop()
        restore()
        s = sim.stats
        print(
            f"sent {s.frames_sent} frames ({s.frames_corrupted} corrupted), "
            f"{s.disconnects} disconnects",
            file=sys.stderr,
            flush=True,
        )
    return 0


def _seconds(text: str) -> float:
    """A positive number of seconds (argparse type)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


def record_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="jaxcal record",
        description="Record a device to a JSON-lines file (crash-safe: fsynced every 0.25 s, so "
        "each sample is on disk within 0.5 s).",
    )
    p.add_argument("--device", choices=DEVICES, required=True)
    p.add_argument(
        "--port", required=True, help="serial URL: /dev/ttyUSB0, a pty path, loop://, socket://..."
    )
    p.add_argument("--out", required=True, help="output .jsonl (appended to if it exists)")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS")
    p.add_argument(
        "--baud",
        type=int,
        default=None,
        help="baud rate (ild1700, robot: the line's; polaris: target)",
    )
    p.add_argument(
        "--tool", action="append", default=[], metavar="ROM", help="polaris tool ROM file (repeat)"
    )
    p.add_argument("--mode", choices=("bx", "tx"), default="bx", help="polaris reply format")
    p.add_argument(
        "--no-break", action="store_true", help="polaris: reset by command, not by a serial break"
    )
    p.add_argument(
        "--measuring-range", type=float, default=50.0, metavar="MM", help="ild1700 range in mm"
    )
    p.add_argument(
        "--sample-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="ild1700 output rate, to back-date readings that arrive together",
    )
    p.add_argument(
        "--convention", default="kuka", help="robot angle convention: kuka, staubli, rotvec"
    )
    p.add_argument(
        "--reconnect-timeout",
        type=float,
        default=10.0,
        metavar="SECONDS",
        help="how long to wait for the port to appear at start-up, or for an unplugged device to "
        "come back",
    )
    p.add_argument(
        "--stall-timeout",
        type=_seconds,
        default=2.0,
        metavar="SECONDS",
        help="reconnect when no sample arrives for this long (default: %(default)s); set it above "
        "the device's sample period for streams slower than one sample per 2 s",
    )
    p.add_argument("--quiet", action="store_true", help="no live counter")
    return p


def _open_session(args: argparse.Namespace):
    from ._ild1700_session import ILD1700
    from ._polaris_session import PolarisTracker
    from ._robot_session import RobotPoseStream

    baud = {"reconnect_timeout_s": args.reconnect_timeout, "stall_timeout_s": args.stall_timeout}
    if args.baud is not None:
        baud["baudrate"] = args.baud
    if args.device == "ild1700":
        return ILD1700(args.port, args.measuring_range, sample_rate_hz=args.sample_rate, **baud)
    if args.device == "robot":
        return RobotPoseStream(args.port, convention=args.convention, **baud)
    return PolarisTracker(
        args.port,
        tools=args.tool,
        mode=args.mode,
        break_wait_s=0.0 if args.no_break else 3.0,
        **baud,
    )


def _out_problem(path: str) -> str | None:
    """Why ``--out`` cannot be recorded to, checked before the device is opened (and without
    creating the file: a recording stopped before its device is ready leaves nothing behind), or
    ``None``."""
    if os.path.isdir(path):
        return f"--out {path} is a directory; give a .jsonl file"
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        return f"--out {path}: folder {folder} does not exist"
    if os.path.exists(path):
        if not os.access(path, os.W_OK):
            return f"--out {path} is not writable"
    elif not os.access(folder, os.W_OK | os.X_OK):
        return f"--out {path}: cannot create a file in {folder}"
    return None


def record_command(argv: list[str]) -> int:
    """``jaxcal record --device D --port URL --out FILE.jsonl [--duration S]``; returns the exit
    code."""
    args = _run_parser(record_parser(), argv)
    if isinstance(args, int):
        return args
    problem = _out_problem(args.out)
    if problem is not None:
        print(f"jaxcal record: error: {problem}", file=sys.stderr)
        return 2
    stop = threading.Event()
    sessions: list = []

    def on_stop() -> None:  # Ctrl-C / SIGTERM: also ends a start-up or a wait for the port
        stop.set()
        for s in sessions:
            s.stop()

    restore = _on_stop_signals(on_stop)
    t0 = time.monotonic()
    last = [t0, 0]
    shown = [False]  # the live counter is on the screen: end its line before a message

    def show_warning(message, *_) -> None:  # one line, not Python's file:line and source
        print("\n" * shown[0] + f"warning: {message}", file=sys.stderr)
        shown[0] = False

    old_show, warnings.showwarning = warnings.showwarning, show_warning
    try:
        try:
            session = _open_session(args)
        except ValueError as e:  # an option value the device does not take (--baud, --convention)
            print(f"jaxcal record: error: {e}", file=sys.stderr)
            return 2
        sessions.append(session)
        if stop.is_set():  # a signal before the session existed
            session.stop()
        with session:
            if stop.is_set():
                print(
                    f"jaxcal record: stopped before {args.device} on {args.port} was ready; "
                    "nothing recorded",
                    file=sys.stderr,
                )
                return 1
            with Recorder(args.out) as rec:
                first = rec.n_written

                def progress(counts: dict[str, int]) -> None:
                    if args.quiet:
                        return
                    now, n = time.monotonic(), counts[args.device]
                    rate = (n - last[1]) / max(now - last[0], 1e-9)
                    last[0], last[1] = now, n
                    dec = session.decoder
                    dropped = getattr(dec, "dropped_bytes", 0)
                    bad = getattr(dec, "crc_errors", getattr(dec, "checksum_errors", 0))
                    sys.stderr.write(
                        f"\r{args.device}: {n} samples  {rate:7.1f}/s  bad checksums {bad}  "
                        f"dropped bytes {dropped}  reconnects {session.reconnects}  "
                        f"synced {rec.n_synced - first}   "
                    )
                    sys.stderr.flush()
                    shown[0] = True

                counts = record(
                    [session], rec, duration_s=args.duration, stop=stop, on_progress=progress
                )
        if not args.quiet:
            sys.stderr.write("\n")
        print(
            f"recorded {counts[args.device]} {args.device} samples to {args.out} "
            f"in {time.monotonic() - t0:.1f} s",
            file=sys.stderr,
        )
        return 0
    except (DeviceError, OSError, ValueError) as e:
        print("\n" * shown[0] + f"jaxcal record: {e}", file=sys.stderr)
        return 1
    finally:
        restore()
        warnings.showwarning = old_show


def collect_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="jaxcal collect",
        description=(
            "Pair recorded streams by time and write pose/point files for jaxcal calibrate."
        ),
    )
    sub = p.add_subparsers(dest="what", required=True, metavar="hand-eye|laser")
    he = sub.add_parser("hand-eye", help="robot + tracker -> two pose files with matching rows")
    he.add_argument(
        "recordings", nargs="+", help=".jsonl recordings (one with both devices, or one each)"
    )
    he.add_argument(
        "--robot", required=True, help="output pose file of T_base_flange (.csv or .json)"
    )
    he.add_argument(
        "--tracker", required=True, help="output pose file of T_cam_tool (.csv or .json)"
    )
    he.add_argument(
        "--handle", default=None, help="tracker port handle, hex (default: the only tracked one)"
    )
    he.add_argument(
        "--stations", action="store_true", help="one averaged row per place the robot stood still"
    )
    he.add_argument("--min-station", type=float, default=0.5, metavar="SECONDS")
    he.add_argument(
        "--frame-rate",
        type=float,
        default=60.0,
        metavar="HZ",
        help="tracker frame rate (--clock device)",
    )
    la = sub.add_parser(
        "laser", help="robot + ILD1700 -> a pose file and a point file with matching rows"
    )
    la.add_argument("recordings", nargs="+")
    la.add_argument("--poses", required=True, help="output pose file (T_base_flange per reading)")
    la.add_argument("--points", required=True, help="output point CSV (x,y,z in the laser frame)")
    la.add_argument(
        "--offset",
        type=float,
        default=0.0,
        metavar="MM",
        help="laser origin to the start of its measuring range",
    )
    for q in (he, la):
        q.add_argument(
            "--latency",
            type=float,
            default=0.0,
            metavar="SECONDS",
            help="how much later the second stream's samples arrive than the robot's",
        )
        q.add_argument("--method", choices=("interpolate", "nearest"), default="interpolate")
        q.add_argument("--max-gap", type=float, default=0.05, metavar="SECONDS")
        q.add_argument(
            "--clock",
            choices=("host", "device"),
            default="host",
            help="time base: host receive times, or the devices' own counters",
        )
        q.add_argument("--convention", default="kuka", help="robot angle convention")
    return p


def collect_command(argv: list[str]) -> int:
    """``jaxcal collect hand-eye|laser RECORDING... --robot/--tracker or --poses/--points``."""
    args = _run_parser(collect_parser(), argv)
    if isinstance(args, int):
        return args
    from ._collect import collect_hand_eye, collect_laser

    common = dict(
        latency_s=args.latency,
        method=args.method,
        max_gap_s=args.max_gap,
        convention=args.convention,
        clock=args.clock,
    )
    try:
        if args.what == "hand-eye":
            n = collect_hand_eye(
                args.recordings,
                args.robot,
                args.tracker,
                handle=args.handle,
                stations=args.stations,
                min_station_s=args.min_station,
                frame_rate_hz=args.frame_rate,
                **common,
            )
            print(f"wrote {n} pose pairs to {args.robot} and {args.tracker}", file=sys.stderr)
        else:
            n = collect_laser(
                args.recordings, args.poses, args.points, offset_mm=args.offset, **common
            )
            print(f"wrote {n} pose/point pairs to {args.poses} and {args.points}", file=sys.stderr)
    except (OSError, ValueError, KeyError) as e:
        print(f"jaxcal collect: {e}", file=sys.stderr)
        return 1
    return 0 if n else 1
