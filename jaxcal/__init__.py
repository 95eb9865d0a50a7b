"""jaxcal: differentiable calibration of robots and their sensors, in JAX.

``import jaxcal`` turns on float64 in JAX (``jax_enable_x64``; through the ``JAX_ENABLE_X64``
environment variable when JAX is not imported yet, so child processes inherit it) and, unless the
user configured one or set ``JAXCAL_NO_CACHE=1``, JAX's persistent compilation cache in
``$XDG_CACHE_HOME/jaxcal`` (default ``~/.cache/jaxcal``), so a second process (a second CLI run, a
new notebook kernel) loads the compiled solvers instead of compiling them again. The public API is
loaded on first attribute access, so ``import jaxcal.devices`` (recorders, serial adapters) starts
without importing JAX at all.
"""

import os as _os
import sys as _sys

_os.environ["JAX_ENABLE_X64"] = "1"
if "jax" in _sys.modules:  # JAX came first: flip the flag in place.
    _sys.modules["jax"].config.update("jax_enable_x64", True)


def _enable_compilation_cache() -> None:
    if _os.environ.get("JAXCAL_NO_CACHE", "") not in ("", "0"):
        return
    base = _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache")
    settings = {
        "jax_compilation_cache_dir": _os.path.join(base, "jaxcal"),
        # Our solvers compile in a few seconds each; cache anything that took more than 0.1 s.
        "jax_persistent_cache_min_compile_time_secs": "0.1",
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


_SUBPACKAGES = ("cli", "devices", "geometry", "handeye", "io", "kinematics", "learn", "lie", "sim", "solve",
                "study", "vision")


def __getattr__(name):
    # PEP 562 lazy re-export of the public API defined in jaxcal._api. Private names fall through to
    # the import system (so `from jaxcal import _checks` imports the submodule, no cycle).
    if name.startswith("_"):
        raise AttributeError(name)
    import importlib

    jax = _sys.modules.get("jax")
    if jax is not None:
        # A first access may happen inside jit/vmap tracing: evaluate module-level constants of the
        # modules imported now eagerly, instead of staging them into (and leaking from) the trace.
        with jax.ensure_compile_time_eval():
            api = importlib.import_module("jaxcal._api")
    else:
        if name in _SUBPACKAGES:
            return importlib.import_module(f"jaxcal.{name}")
        api = importlib.import_module("jaxcal._api")
    if name in _SUBPACKAGES:
        return importlib.import_module(f"jaxcal.{name}")
    try:
        value = getattr(api, name)
    except AttributeError:
        raise AttributeError(f"module 'jaxcal' has no attribute {name!r}") from None
    globals()[name] = value
    return value


def __dir__():
    import importlib

    return sorted(set(globals()) | set(importlib.import_module("jaxcal._api").__all__))
