"""``jaxcal bench``: run the benchmark modules ``bench/bench_*.py`` of a source checkout."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path


def _bench_dir() -> Path:
    for base in (Path.cwd(), *Path(__file__).resolve().parents):
        d = base / "bench"
        if (d / "__init__.py").exists() or list(d.glob("bench_*.py")):
            return d
    raise FileNotFoundError(
        "no bench/ folder found: run `jaxcal bench` from a jaxcal source checkout"
    )


def run_bench(names: list[str] | None = None) -> int:
    d = _bench_dir()
    sys.path.insert(0, str(d.parent))
    modules = sorted(p.stem for p in d.glob("bench_*.py"))
    if names:
        wanted = {n if n.startswith("bench_") else f"bench_{n}" for n in names}
        missing = wanted - set(modules)
        if missing:
            raise ValueError(f"unknown bench modules {sorted(missing)}; available: {modules}")
        modules = [m for m in modules if m in wanted]
    for name in modules:
        print(f"=== {name} ===", flush=True)
        importlib.import_module(f"bench.{name}").main()
    return 0
