"""jaxcal: differentiable calibration of robots and their sensors, in JAX.

``import jaxcal`` turns on float64 in JAX (``jax_enable_x64``; through the ``JAX_ENABLE_X64``
environment variable when JAX is not imported yet, so child processes inherit it) and, unless the
user configured one or set ``JAXCAL_NO_CACHE=1``, JAX's persistent compilation cache in
``$XDG_CACHE_HOME/jaxcal`` (default ``~/.cache/jaxcal``), so a second process (a second CLI run, a
new notebook kernel) loads the compiled solvers instead of compiling them again.

The public API (``jaxcal._api``, listed again in the ``TYPE_CHECKING`` block below for editors and
type checkers) is loaded on first attribute access, so ``import jaxcal.devices`` (recorders, serial
adapters) starts without importing JAX at all.
"""

import os as _os
import sys as _sys
import typing as _typing

_os.environ["JAX_ENABLE_X64"] = "1"
if "jax" in _sys.modules:  # JAX came first: flip the flag in place.
    _sys.modules["jax"].config.update("jax_enable_x64", True)


def _cache_dir() -> str | None:
    """jaxcal's cache folder, ``$XDG_CACHE_HOME/jaxcal`` (default ``~/.cache/jaxcal``), or None
    when ``JAXCAL_NO_CACHE`` turns caching off: JAX's compiled programs and
    :mod:`jaxcal._program_store`'s live there."""
    if _os.environ.get("JAXCAL_NO_CACHE", "") not in ("", "0"):
        return None
    base = _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache")
    return _os.path.join(base, "jaxcal")


def _enable_compilation_cache() -> None:
    cache = _cache_dir()
    if cache is None:
        return
    settings = {
        "jax_compilation_cache_dir": cache,
        # Cache every program, the small eager ones included (a CLI run compiles dozens of them).
        "jax_persistent_cache_min_compile_time_secs": "0",
        "jax_persistent_cache_min_entry_size_bytes": "0",
    }
    jax = _sys.modules.get("jax")
    for name, value in settings.items():
        env = name.upper()
        if env in _os.environ:
            continue  # the user's own setting wins
        if jax is None:
            _os.environ[env] = value
        elif name == "jax_compilation_cache_dir":
            if getattr(jax.config, name) is None:
                jax.config.update(name, value)
        else:
            jax.config.update(name, type(getattr(jax.config, name))(value))


_enable_compilation_cache()

__version__ = "0.1.0"


if _typing.TYPE_CHECKING:  # what __getattr__ serves, spelled out for editors and type checkers
    from . import cli as cli, devices as devices
    from ._api import (
        CalibrationResult as CalibrationResult,
        CylinderFit as CylinderFit,
        FrameFit as FrameFit,
        LaserFit as LaserFit,
        LineFit as LineFit,
        PivotFit as PivotFit,
        PlaneFit as PlaneFit,
        Pose as Pose,
        Result as Result,
        Solution as Solution,
        SphereFit as SphereFit,
        Statistics as Statistics,
        calibrate_camera as calibrate_camera,
        calibrate_kinematics as calibrate_kinematics,
        calibrate_laser as calibrate_laser,
        fit_cube_corner as fit_cube_corner,
        fit_cylinder as fit_cylinder,
        fit_line as fit_line,
        fit_plane as fit_plane,
        fit_sphere as fit_sphere,
        geometry as geometry,
        groove_frame as groove_frame,
        hand_eye as hand_eye,
        handeye as handeye,
        io as io,
        kinematic_hand_eye as kinematic_hand_eye,
        kinematics as kinematics,
        laser_points as laser_points,
        learn as learn,
        least_squares as least_squares,
        lie as lie,
        mean_pose as mean_pose,
        pivot_calibration as pivot_calibration,
        plot as plot,
        probe_tips as probe_tips,
        robot_world_hand_eye as robot_world_hand_eye,
        sim as sim,
        solve as solve,
        solve_axbycz as solve_axbycz,
        solve_axxb as solve_axxb,
        solve_axyb as solve_axyb,
        study as study,
        tool_frame_from_probe as tool_frame_from_probe,
        vision as vision,
    )

# Subpackages are imported alone (``jaxcal.devices`` and ``jaxcal.cli`` without JAX); every other
# public name comes from ``jaxcal._api``, through the subpackage it lives in (``_HOME``), so a first
# ``jaxcal.hand_eye`` imports the hand-eye family only (a CLI run: 0.24 s less than all of _api;
# tests/test_api.py keeps _HOME equal to _api).
_SUBPACKAGES = frozenset(
    {
        "cli",
        "devices",
        "geometry",
        "handeye",
        "io",
        "kinematics",
        "learn",
        "lie",
        "plot",
        "sim",
        "solve",
        "study",
        "vision",
    }
)

_HOME = {
    "CalibrationResult": "handeye",
    "CylinderFit": "geometry",
    "FrameFit": "geometry",
    "LaserFit": "geometry",
    "LineFit": "geometry",
    "PivotFit": "geometry",
    "PlaneFit": "geometry",
    "Pose": "solve",
    "Result": "solve",
    "Solution": "solve",
    "SphereFit": "geometry",
    "Statistics": "solve",
    "calibrate_camera": "vision",
    "calibrate_kinematics": "kinematics",
    "calibrate_laser": "geometry",
    "fit_cube_corner": "geometry",
    "fit_cylinder": "geometry",
    "fit_line": "geometry",
    "fit_plane": "geometry",
    "fit_sphere": "geometry",
    "groove_frame": "geometry",
    "hand_eye": "handeye",
    "kinematic_hand_eye": "kinematics",
    "laser_points": "geometry",
    "least_squares": "solve",
    "mean_pose": "geometry",
    "pivot_calibration": "geometry",
    "probe_tips": "geometry",
    "robot_world_hand_eye": "handeye",
    "solve_axbycz": "handeye",
    "solve_axxb": "handeye",
    "solve_axyb": "handeye",
    "tool_frame_from_probe": "geometry",
}


def _import(module: str):
    import importlib

    jax = _sys.modules.get("jax")
    if jax is None:
        return importlib.import_module(module)
    # A first access may happen inside jit/vmap tracing: evaluate the module-level constants of the
    # modules imported now eagerly, instead of staging them into (and leaking from) the trace.
    with jax.ensure_compile_time_eval():
        return importlib.import_module(module)


def __getattr__(name: str):
    # PEP 562: load on first access, then cache in the module's namespace. Private names fall
    # through to the import system (so `from jaxcal import _checks` imports the submodule, no
    # cycle).
    if name.startswith("_"):
        raise AttributeError(name)
    if name in _SUBPACKAGES:
        value = _import(f"jaxcal.{name}")
    elif name in _HOME:
        value = getattr(_import(f"jaxcal.{_HOME[name]}"), name)
    else:
        raise AttributeError(f"module 'jaxcal' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | _SUBPACKAGES | set(_import("jaxcal._api").__all__))
