"""Entry point of the ``jaxcal`` command: dispatches to subcommands."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = argparse.ArgumentParser(prog="jaxcal", description="Differentiable robot and sensor calibration.")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("demo", help="calibrate simulated data and print the result with its uncertainty")
    args = parser.parse_args(argv)
    if args.command == "demo":
        from ._demo import run_demo

        return run_demo()
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
