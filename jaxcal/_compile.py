"""How the solvers' programs are compiled: one problem (or a handful) for a quick first call, large
batches for run time.

A single calibration runs its compiled program a few times (milliseconds each) after compiling it
once (seconds), so there the compile time is what a user waits for. XLA's CPU backend at
optimisation level 0 and without its newer fusion emitters compiles the hand-eye program about
twice as fast for the same per-call time (measured, 2-core CPU, one 20-pose ``hand_eye``: first
call 11.9 s -> 5.8 s, later calls 1.7 -> 2.1 ms); a batch of thousands of problems keeps XLA's
defaults, whose faster kernels pay back there. The options apply to jaxcal's own programs only,
never to the user's other JAX code, and only on the CPU backend; under the user's ``jit``/``vmap``
jaxcal's program is inlined into theirs and compiled with their options.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import jax

from . import _program_store

# XLA debug options for programs solving at most SMALL_BATCH problems (CPU backend).
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}
SMALL_BATCH = 16


@functools.cache
def _on_cpu() -> bool:
    return jax.default_backend() == "cpu"


def batch_size(shape: tuple[int, ...], n_lead: int) -> int:
    """The number of problems in an array of ``shape`` whose first ``n_lead`` axes are the batch."""
    return math.prod(shape[:n_lead])


def jit_by_size(
    fun: Callable,
    n_problems: Callable[..., int],
    *,
    small: Callable | None = None,
    jit=jax.jit,
    name: str | None = None,
    **jit_kwargs,
):
    """``fun`` jitted twice (``jit`` = ``jax.jit`` or ``equinox.filter_jit``, with ``jit_kwargs``):
    calls for at most :data:`SMALL_BATCH` problems (``n_problems(*args, **kwargs)``) run the
    program compiled with :data:`FAST_COMPILE` on CPU, larger batches the default one.

    ``small``: the function compiled for those small calls instead of ``fun`` (same signature and
    results; e.g. in forms that compile quicker and run slower batched).

    ``name`` (unique to this program, with ``jit=jax.jit``): the small calls' compiled programs
    are also kept on disk (:mod:`jaxcal._program_store`), so a new process neither traces nor
    compiles them again."""
    default = jit(fun, **jit_kwargs)
    fast = jit(fun if small is None else small, compiler_options=FAST_COMPILE, **jit_kwargs)
    stored = None
    if name is not None and jit is jax.jit:
        static = jit_kwargs.get("static_argnames", ())
        static = (static,) if isinstance(static, str) else tuple(static)
        stored = _program_store.StoredProgram(fast, name, static)

    @functools.wraps(fun)
    def call(*args, **kwargs):
        # Traced (inside the caller's jit/vmap/grad): inlined into their program, their options.
        traced = any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(args))
        if not traced and _on_cpu() and n_problems(*args, **kwargs) <= SMALL_BATCH:
            if stored is not None and _program_store.directory() is not None:
                return stored(*args, **kwargs)
            return fast(*args, **kwargs)
        return default(*args, **kwargs)

    call.fast, call.default = fast, default  # the two jitted programs (tests read their caches)
    return call
