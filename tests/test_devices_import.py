"""``import jaxcal.devices`` (and the simulators, and the CLI functions) must not import JAX, so a
recorder starts fast and runs where JAX is not installed."""

from __future__ import annotations

import subprocess
import sys


def run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)


def test_import_devices_without_jax() -> None:
    r = run(
        "import sys, jaxcal.devices, jaxcal.devices.sim, jaxcal.devices._cli; "
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib', "
        "'equinox', 'optimistix'));"
        "assert not bad, bad"
    )
    assert r.returncode == 0, r.stderr


def test_devices_never_import_jax_even_when_blocked() -> None:
    # With jax made unimportable, every devices module still loads (no hidden lazy jax import).
    r = run(
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('jax', 'jaxlib'):\n"
        "            raise ImportError('jax is blocked in this test')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import importlib, pkgutil, jaxcal.devices as d, jaxcal.devices.sim as s\n"
        "for pkg in (d, s):\n"
        "    for m in pkgutil.iter_modules(pkg.__path__):\n"
        "        importlib.import_module(pkg.__name__ + '.' + m.name)\n"
    )
    assert r.returncode == 0, r.stderr
