"""jaxcal.plot draws through matplotlib's object API: it never switches the user's backend or
imports pyplot, and library code does not reach into the command-line package."""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

import jax
import numpy as np

import jaxcal as jc
from jaxcal import plot

ROOT = pathlib.Path(jc.__file__).parent


def test_plots_leave_the_backend_and_pyplot_alone(tmp_path):
    code = (
        "import sys, matplotlib, numpy as np\n"
        "matplotlib.use('svg')\n"
        "import jaxcal.plot as P\n"
        "fig, ax = P.figure(figsize=(2, 2)); ax.plot([0, 1]); P.save(fig, sys.argv[1])\n"
        "assert matplotlib.get_backend() == 'svg', matplotlib.get_backend()\n"
        "assert 'matplotlib.pyplot' not in sys.modules\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "a.png")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "a.png").read_bytes()[:4] == b"\x89PNG"


def test_hand_eye_residual_plot(tmp_path):
    prob = jc.sim.hand_eye_problem(jax.random.PRNGKey(0), 8, 1e-3, 1e-3)
    r = jc.hand_eye(prob.T_base_gripper, prob.T_cam_target, method="park")
    out = plot.plot_hand_eye_residuals(
        prob.T_base_gripper, prob.T_cam_target, r, tmp_path / "r.png", unit="mm"
    )
    assert out == str(tmp_path / "r.png") and (tmp_path / "r.png").stat().st_size > 1000
    ang, dist = plot.hand_eye_pose_residuals(prob.T_base_gripper, prob.T_cam_target, r.X)
    assert ang.shape == dist.shape == (len(prob.T_base_gripper),) and np.all(np.isfinite(dist))


def test_library_code_never_imports_the_cli():
    offenders = []
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT)
        if rel.parts[0] in ("cli", "__main__.py") or str(rel) == "__init__.py":
            # the command itself, and the package root declaring `jc.cli` for type checkers
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                mod = "." * node.level + (node.module or "")
                names = [a.name for a in node.names]
                if (
                    "cli" in mod.split(".")
                    or (mod.strip(".") == "" and "cli" in names)
                    or mod.startswith("jaxcal.cli")
                ):
                    offenders.append(f"{rel}:{node.lineno}")
            elif isinstance(node, ast.Import) and any(
                a.name.startswith("jaxcal.cli") for a in node.names
            ):
                offenders.append(f"{rel}:{node.lineno}")
    assert not offenders, offenders
