"""Run every benchmark module in this folder (or those named on the command line)."""

from __future__ import annotations

import importlib
import inspect
import pathlib
import sys


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    here = pathlib.Path(__file__).parent
    names = argv or sorted(p.stem for p in here.glob("bench_*.py"))
    for name in names:
        print(f"\n== {name} ==", flush=True)
        module = importlib.import_module(f"bench.{name}")
        run = module.main
        takes_argv = "argv" in inspect.signature(run).parameters
        run([]) if takes_argv else run()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
