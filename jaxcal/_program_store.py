"""Compiled single-problem programs kept on disk, so that a new process (a second CLI run, a new
notebook kernel) calls them without tracing, lowering or compiling anything.

JAX's persistent compilation cache skips only XLA's compile: its key is the lowered program, so a
new process still traces and lowers every function first (measured, 2-core CPU, a second
``jaxcal calibrate hand-eye`` run: 2.2 s tracing + 1.2 s lowering of its 5.6 s). Here the key is
what determines the program without tracing it -- the function, its static options, the shapes and
dtypes of its arguments, the source of jaxcal, the versions of jax/jaxlib and XLA's flags -- and
the value is the serialized executable (``jax.experimental.serialize_executable``) with the
structure of its outputs.

The files live beside JAX's cache (``$XDG_CACHE_HOME/jaxcal/programs``, default
``~/.cache/jaxcal``) and are off with ``JAXCAL_NO_CACHE=1``. Loading one runs a pickle of this
user's own cache directory, the same trust JAX's persistent cache asks for. Any failure to read,
write or serialize falls back to compiling in the process: the store can only save time.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import os
import pickle
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

_FORMAT = 2  # bump when what a file holds changes (2: files from JAX-cache hits, see below)


class _CacheHits:
    """How many executables JAX has served from its own persistent cache in this process (a
    ``jax.monitoring`` listener, registered on first use). An executable JAX *loaded* from that
    cache serializes again without its compiled kernels: stored, it fails in the next process
    ("Function pad_bitcast_fusion not found", measured with jax 0.10.2). Only programs compiled
    in this process are stored."""

    count = 0
    _listening = False

    @classmethod
    def now(cls) -> int:
        if not cls._listening:
            cls._listening = True
            jax.monitoring.register_event_listener(cls._on_event)
        return cls.count

    @classmethod
    def _on_event(cls, event: str, **_) -> None:
        if event == "/jax/compilation_cache/cache_hits":
            cls.count += 1


class _Leaf:
    """Stands for an array in a pickled skeleton of a pytree (whose structure is what we keep:
    PyTreeDefs of equinox Modules do not survive pickling, Module instances do)."""


@functools.cache
def directory() -> Path | None:
    """Where the programs are kept (``programs`` in jaxcal's cache folder, beside JAX's cache), or
    None when caching is off (``JAXCAL_NO_CACHE``)."""
    from . import _cache_dir

    cache = _cache_dir()
    return None if cache is None else Path(cache) / "programs"


@functools.cache
def _environment_digest() -> str:
    """What besides the call decides the program: jaxcal's source, the JAX/XLA versions and
    settings, the device."""
    import jaxlib

    digest = hashlib.sha256()
    package = Path(__file__).resolve().parent
    for path in sorted(package.rglob("*.py")):
        digest.update(str(path.relative_to(package)).encode())
        digest.update(path.read_bytes())
    device = jax.devices()[0]
    for part in (
        _FORMAT,
        sys.version,
        jax.__version__,
        jaxlib.__version__,
        jax.config.jax_enable_x64,
        os.environ.get("XLA_FLAGS", ""),
        device.platform,
        getattr(device, "device_kind", ""),
        _cpu_features(),  # a cache shared between machines (a network home) must not mix ISAs
    ):
        digest.update(repr(part).encode())
    return digest.hexdigest()


def _cpu_features() -> str:
    import platform

    try:
        with open("/proc/cpuinfo") as fh:
            flags = next((line for line in fh if line.startswith(("flags", "Features"))), "")
    except OSError:  # not Linux
        flags = ""
    return platform.machine() + platform.processor() + flags


@functools.cache
def _prepare_custom_calls() -> None:
    """Set up what a loaded program may call outside its own code. jaxlib initialises its CPU
    LAPACK kernels (SVD, eigh, ...) only while lowering a program that uses one; a program loaded
    from disk is never lowered, and without this its first LAPACK call dereferenced an unset
    function pointer (a segfault in a second process' solve_axbycz, jax 0.10.2)."""
    try:
        from jaxlib import lapack

        lapack._lapack.initialize()
    except Exception:  # another jaxlib layout: lower (not compile) a program that calls LAPACK
        import numpy as np

        jax.jit(jax.numpy.linalg.svd).lower(np.eye(2))


def _abstract(leaf) -> tuple:
    aval = jax.api_util.shaped_abstractify(leaf)
    return (aval.shape, str(aval.dtype), aval.weak_type)


class StoredProgram:
    """``jitted`` (a ``jax.jit`` function whose static arguments are ``static_argnames``), called
    through compiled programs looked up first in this process, then on disk, and compiled (and
    stored) only when neither has it. Calls must be concrete (no tracers)."""

    def __init__(self, jitted: Callable, name: str, static_argnames: tuple[str, ...]):
        self._jitted = jitted
        self._name = name
        self._static = frozenset(static_argnames)
        # Static arguments may come by position too (as jax.jit resolves its static_argnames).
        params = list(inspect.signature(jitted).parameters)
        self._static_positions = frozenset(i for i, p in enumerate(params) if p in self._static)
        self._programs: dict[Any, Any] = {}

    def __call__(self, *args, **kwargs):
        static = tuple(
            [(i, args[i]) for i in sorted(self._static_positions) if i < len(args)]
            + sorted((k, v) for k, v in kwargs.items() if k in self._static)
        )
        dynamic_args = [a for i, a in enumerate(args) if i not in self._static_positions]
        dynamic = {k: v for k, v in kwargs.items() if k not in self._static}
        leaves, treedef = jax.tree_util.tree_flatten((dynamic_args, dynamic))
        key = (treedef, tuple(_abstract(x) for x in leaves), static)
        program = self._programs.get(key)
        if program is None:
            program = self._programs[key] = self._load_or_compile(
                key, args, kwargs, dynamic_args, dynamic
            )
        # The compiled program takes the dynamic arguments only (jax.stages.Compiled).
        return program(*dynamic_args, **dynamic)

    def _load_or_compile(self, key, args, kwargs, dynamic_args, dynamic):
        from jax.experimental import serialize_executable

        directory_ = directory()
        path = None
        if directory_ is not None:
            name = hashlib.sha256(
                repr((self._name, key, _environment_digest())).encode()
            ).hexdigest()
            path = directory_ / f"{name[:40]}.program"
            try:
                blob, in_skeleton, out_skeleton = pickle.loads(path.read_bytes())
                _prepare_custom_calls()
                return serialize_executable.deserialize_and_load(
                    blob,
                    jax.tree_util.tree_structure(in_skeleton),
                    jax.tree_util.tree_structure(out_skeleton),
                )
            except Exception:  # absent, truncated, from another version: compile instead
                pass
        hits = _CacheHits.now()
        compiled = self._jitted.lower(*args, **kwargs).compile()
        if path is not None and _CacheHits.now() == hits:
            try:
                blob, in_tree, out_tree = serialize_executable.serialize(compiled)
                # Stored only once it has run as loaded back: an executable JAX took from its
                # in-memory cache, compiled earlier in this process from a persistent-cache hit
                # (no hit counted here), serializes without its kernels too.
                loaded = serialize_executable.deserialize_and_load(blob, in_tree, out_tree)
                jax.block_until_ready(loaded(*dynamic_args, **dynamic))
                doc = pickle.dumps(
                    (
                        blob,
                        jax.tree_util.tree_unflatten(in_tree, [_Leaf()] * in_tree.num_leaves),
                        jax.tree_util.tree_unflatten(out_tree, [_Leaf()] * out_tree.num_leaves),
                    )
                )
                path.parent.mkdir(parents=True, exist_ok=True)
                # Written whole, then renamed: a concurrent reader sees no file or all of it.
                fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
                try:
                    with os.fdopen(fd, "wb") as fh:
                        fh.write(doc)
                    os.replace(tmp, path)
                finally:
                    if os.path.exists(tmp):
                        os.unlink(tmp)
            except Exception:  # read-only disk, a program that cannot be serialized: run anyway
                pass
        return compiled
