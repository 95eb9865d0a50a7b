"""How the solvers' programs are compiled: one problem (or a handful) for a quick first call, large
batches for run time.

A single calibration runs its compiled program a few times (milliseconds each) after compiling it
once (seconds), so there the compile time is what a user waits for. XLA's CPU backend at
optimisation level 0 and without its newer fusion emitters compiles the hand-eye program about
twice as fast for the same per-call time (measured, 2-core CPU, one 20-pose ``hand_eye``: first
call 11.9 s -> 5.8 s, later calls 1.7 -> 2.1 ms); a batch of thousands of problems keeps XLA's
defaults, whose faster kernels pay back there.

A few problems (at most :data:`SMALL_BATCH`) run the single-problem program once each where the
solver says how to split them (``one_problem``): a batch of 4 problems then costs no compile after
one call (or a stored program from an earlier process), where it used to compile a program of its
own for each batch shape, several seconds each, to save milliseconds of run time (measured, 2-core
CPU, hand_eye on 20 poses: after one call, a batch of 4 took 0.17-0.21 s instead of 6.4-7.1 s; a
compiled batch of 16 then runs in 16-17 ms instead of 7-12 ms: larger batches keep one program).

A large batch on CPU is split into as many equal chunks as there are usable cores, each run by the
same compiled program on a thread of its own (XLA releases the GIL while it runs). The programs are
a long chain of small batched operations, which XLA's own intra-op threads parallelise poorly:
measured, 2-core CPU, 1000 hand-eye problems x 20 poses, one call 137-172 ms, two 500-problem
chunks on two threads 62-68 ms. Those programs compile without Eigen's multi-threaded matrix
products (the threads already use the cores) and with XLA's older loop emitters (compile 11.2 ->
8.9 s, the same run time).

The options apply to jaxcal's own programs only, never to the user's other JAX code, and only on
the CPU backend; under the user's ``jit``/``vmap`` jaxcal's program is inlined into theirs and
compiled with their options.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import contextvars
import functools
import math
import os
from collections.abc import Callable

import jax
import numpy as np

from . import _program_store
from ._branch import _BatchTracer

# XLA debug options for programs solving at most SMALL_BATCH problems (CPU backend). Their code
# generation is not split into parts compiled in parallel: for the 20-pose hand_eye program the
# split itself took 0.31-0.48 s and saved 0.1 s of generation (compile 2.6 against 2.9 s, means of
# 4 alternating compiles with the profiler on, 2-core CPU); a 1024-problem sweep program's
# generation takes twice as long unsplit, so the batch options keep XLA's default.
FAST_COMPILE = {
    "xla_backend_optimization_level": 0,
    "xla_cpu_use_fusion_emitters": False,
    "xla_cpu_parallel_codegen_split_count": 1,
}
SMALL_BATCH = 16
# ... and for larger batches on CPU (see the module docstring).
BATCH_OPTIONS = {"xla_cpu_multi_thread_eigen": False, "xla_cpu_use_fusion_emitters": False}
# ... and for study.monte_carlo's sweeps, which compile a program (simulation, solve, errors) to
# run it a known number of times: LLVM at optimisation level 1 compiles the 10^4-problem hand-eye
# sweep in 12.5 s instead of 19.9-23 s, and ran it as fast (0.74 against 0.84 s for 5000 problems;
# measured, 2-core CPU). hand_eye's own batch program keeps the default level: it ran 13 % slower
# at 1. (An optimisation level the user sets in XLA_FLAGS is kept, for both tiers below.)
_USER_LEVEL = "xla_backend_optimization_level" in os.environ.get("XLA_FLAGS", "")
SWEEP_OPTIONS = {**BATCH_OPTIONS, **({} if _USER_LEVEL else {"xla_backend_optimization_level": 1})}
# ... and the quick tier of a sweep's solver program: LLVM at level 0, traced in the compact forms
# (compact_forms below). The 20-pose hand-eye solver program then costs about 4.5 s to trace,
# lower and compile instead of 8.6 s and runs 2.9x slower (200 against 69 us per problem, 2-core
# CPU): the quicker whole for a sweep of fewer than about 4.1 s / 131 us = 30000 problems.
QUICK_SWEEP_OPTIONS = {
    **BATCH_OPTIONS,
    **({} if _USER_LEVEL else {"xla_backend_optimization_level": 0}),
}
# A sweep of at most this many problems runs the quick tier (study.monte_carlo(optimize=None)) ...
QUICK_SWEEP_PROBLEMS = 30_000
# ... and so do later sweeps of the same programs until the quick tier has solved this many: by
# then its slower run has cost about the optimised program's trace and compile (8.6 s / 131 us;
# ski rental: never more than about twice the better choice in hindsight).
QUICK_SWEEP_TOTAL = 60_000
# A thread's share of a split batch is at least this many problems.
MIN_CHUNK = 32


# Whether functions traced in place under the caller's vmap-in-jit use their compact forms (see
# compact_forms); a context variable, so it holds for the trace running in this thread only.
_COMPACT_FORMS = contextvars.ContextVar("jaxcal_compact_forms", default=False)


@contextlib.contextmanager
def compact_forms():
    """Within: solvers traced in place under the caller's ``vmap`` inside their ``jit`` (what
    ``study.monte_carlo`` compiles) take the compact forms of their small programs, where they have
    them (hand_eye's normal equations as a few stacked reductions). A sweep's quick tier (LLVM
    level 0) is traced in them: the 1024-problem hand-eye program traced in 2.1-2.8 s against
    2.8-3.9 s and compiled in 1.7-2.9 s against 3.0-3.7 s, and ran as fast at level 0 (0.19-0.20
    against 0.17-0.22 s), but 40 % slower at level 1, where the full forms are traced."""
    token = _COMPACT_FORMS.set(True)
    try:
        yield
    finally:
        _COMPACT_FORMS.reset(token)


@functools.cache
def _on_cpu() -> bool:
    return jax.default_backend() == "cpu"


def batch_size(shape: tuple[int, ...], n_lead: int) -> int:
    """The number of problems in an array of ``shape`` whose first ``n_lead`` axes are the batch."""
    return math.prod(shape[:n_lead])


def runs_small(n_problems: int) -> bool:
    """Whether an eager call for ``n_problems`` runs the small-call program (CPU, at most
    :data:`SMALL_BATCH`): one problem at a time, where the solver says how (``one_problem``)."""
    return n_problems <= SMALL_BATCH and _on_cpu()


def problems_along(arrays, n_lead: int):
    """``(lead, per_problem)``: the leading shape of ``arrays`` (their first ``n_lead`` axes) and,
    problem by problem in C order, the tuple of each array's slice (a ``one_problem`` helper)."""
    lead = np.shape(arrays[0])[:n_lead]
    flat = [np.reshape(a, (-1, *np.shape(a)[n_lead:])) for a in arrays]
    return lead, [tuple(a[i] for a in flat) for i in range(math.prod(lead))]


def workers() -> int:
    """Threads a large batch is split over: ``JAXCAL_THREADS`` if set, else the usable cores."""
    env = os.environ.get("JAXCAL_THREADS")
    if env:
        return max(1, int(env))
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def jit_by_size(
    fun: Callable,
    n_problems: Callable[..., int],
    *,
    small: Callable | None = None,
    jit=jax.jit,
    name: str | None = None,
    batch_args: tuple[int, ...] = (),
    one_problem: Callable | None = None,
    **jit_kwargs,
):
    """``fun`` jitted twice (``jit`` = ``jax.jit`` or ``equinox.filter_jit``, with ``jit_kwargs``):
    calls for at most :data:`SMALL_BATCH` problems (``n_problems(*args, **kwargs)``) run the
    program compiled with :data:`FAST_COMPILE` on CPU, larger batches the one compiled with
    :data:`BATCH_OPTIONS` (XLA's defaults off CPU).

    ``small``: the function compiled for those small calls instead of ``fun`` (same signature and
    results; e.g. in forms that compile quicker and run slower batched).

    ``batch_args``: the positional arguments whose array leaves all carry the problems on their
    leading axis (and every array in ``fun``'s result does too): a large batch on CPU is then split
    along that axis over :func:`workers` threads, at least :data:`MIN_CHUNK` problems each, and the
    results are joined.

    ``one_problem(args, kwargs)``: ``None`` for a single problem, else ``(lead, calls)``: the
    batch's leading shape and one ``(args, kwargs)`` per problem (in C order) for the single-problem
    program. A small batch on CPU then runs that program once per problem, and the results are
    stacked: every small batch shares the one program of a single call (and its copy on disk)
    instead of compiling one per batch shape (seconds each) to save a few milliseconds of run time.

    ``name`` (unique to this program, with ``jit=jax.jit``): the small calls' compiled programs
    are also kept on disk (:mod:`jaxcal._program_store`), so a new process neither traces nor
    compiles them again."""
    default = jit(fun, **jit_kwargs)
    batch = jit(fun, compiler_options=BATCH_OPTIONS, **jit_kwargs)
    fast = jit(fun if small is None else small, compiler_options=FAST_COMPILE, **jit_kwargs)
    stored = None
    if name is not None and jit is jax.jit:
        static = jit_kwargs.get("static_argnames", ())
        static = (static,) if isinstance(static, str) else tuple(static)
        stored = _program_store.StoredProgram(fast, name, static)
    compiled: set = set()  # signatures of the chunks already compiled (the first runs alone)

    @functools.wraps(fun)
    def call(*args, **kwargs):
        # Traced (inside the caller's jit/vmap/grad): inlined into their program, their options.
        leaves = jax.tree_util.tree_leaves(args)
        traced = any(isinstance(x, jax.core.Tracer) for x in leaves)
        if traced and any(_vmapped_in_jit(x) for x in leaves):
            # The caller's vmap inside their jit (study.monte_carlo): traced in place, so the
            # function sees the batch (jaxcal._branch.cond_any branches on it); a nested jit
            # would hide it and be inlined into their program anyway. Inside compact_forms() (a
            # sweep's quick tier) the compact forms of the small programs.
            use = small if (small is not None and _COMPACT_FORMS.get()) else fun
            return use(*args, **kwargs)
        if traced or not _on_cpu():
            return default(*args, **kwargs)
        n = n_problems(*args, **kwargs)
        if runs_small(n):
            single = (
                stored if stored is not None and _program_store.directory() is not None else fast
            )
            parts = None if one_problem is None else one_problem(args, kwargs)
            if parts is None or not parts[1]:  # one problem, or an empty batch
                return single(*args, **kwargs)
            lead, calls = parts
            return _stacked([single(*a, **k) for a, k in calls], lead)
        if batch_args:
            lead = np.shape(jax.tree_util.tree_leaves(args[batch_args[0]])[0])[0]
            k = min(workers(), n // MIN_CHUNK, lead)
            if k > 1:
                return _split_call(batch, args, kwargs, batch_args, lead, k, compiled)
        return batch(*args, **kwargs)

    call.fast, call.default, call.batch, call.stored = fast, default, batch, stored  # (for tests)
    return call


def _stacked(outs: list, lead: tuple[int, ...]):
    """The single-problem results ``outs`` (C order) as one result with leading shape ``lead``."""

    def stack(*xs):
        a = np.stack([np.asarray(x) for x in xs])
        return a.reshape(lead + a.shape[1:])

    return _to_device(jax.tree_util.tree_map(stack, *outs))


def _vmapped_in_jit(x) -> bool:
    """Whether ``x`` is traced by a ``vmap`` whose values are themselves traced (by a ``jit``)."""
    return (
        _BatchTracer is not None
        and isinstance(x, _BatchTracer)
        and isinstance(getattr(x, "val", None), jax.core.Tracer)
    )


def _signature(args, kwargs):
    """What decides the compiled program of a call: the argument structure, the shapes and dtypes
    of its arrays and the values of everything else."""
    leaves, tree = jax.tree_util.tree_flatten((args, kwargs))
    parts = [
        (np.shape(x), str(x.dtype)) if hasattr(x, "dtype") and hasattr(x, "shape") else repr(x)
        for x in leaves
    ]
    return str(tree), tuple(parts)


# XLA:CPU reads a host array in place when its data are aligned to this many bytes; otherwise each
# call copies it first (numpy's large arrays start 16 bytes past a page: a 1000 x 20-pose batch's
# two halves cost 0.8 ms each to copy, 6 % of a hand_eye call, on a 2-core CPU).
_HOST_ALIGN = 64


def _take_aligned(x, rows):
    """``np.asarray(x)[rows]`` in a fresh buffer whose data are :data:`_HOST_ALIGN`-aligned (a
    private temporary, never written after the call reads it)."""
    x = np.asarray(x)
    shape = (len(rows),) + x.shape[1:]
    size = math.prod(shape) * x.dtype.itemsize
    raw = np.empty(size + _HOST_ALIGN, np.uint8)
    start = (-raw.ctypes.data) % _HOST_ALIGN
    out = raw[start : start + size].view(x.dtype).reshape(shape)
    np.take(x, rows, axis=0, out=out)
    return out


def _split_call(program, args, kwargs, batch_args, lead, k, compiled):
    """``program(*args, **kwargs)`` as ``k`` equal chunks of the leading axis of ``batch_args``
    (the last problem repeated to fill the last chunk), run on ``k`` threads and joined."""
    size = -(-lead // k)
    rows = np.minimum(np.arange(k * size), lead - 1).reshape(k, size)

    def chunk(i):
        part = list(args)
        for a in batch_args:
            part[a] = jax.tree_util.tree_map(lambda x: _take_aligned(x, rows[i]), args[a])
        return tuple(part)

    chunks = [chunk(i) for i in range(k)]
    sig = _signature(chunks[0], kwargs)
    outs = [None] * k
    first = 0
    if sig not in compiled:  # compile once, on this thread, before the others start
        outs[0] = jax.block_until_ready(program(*chunks[0], **kwargs))
        compiled.add(sig)
        first = 1
    with concurrent.futures.ThreadPoolExecutor(k - first) as pool:
        futures = {
            i: pool.submit(lambda c: jax.block_until_ready(program(*c, **kwargs)), chunks[i])
            for i in range(first, k)
        }
        for i, f in futures.items():
            outs[i] = f.result()

    def join(*xs):
        if not hasattr(xs[0], "shape") or np.ndim(xs[0]) == 0:
            return xs[0]
        return np.concatenate([np.asarray(x) for x in xs], 0)[:lead]

    # One transfer for all the joined arrays: a jnp.asarray per leaf cost 3.2 ms for hand_eye's
    # 24 result arrays of 1000 problems, this 0.9 ms (2-core CPU).
    return _to_device(jax.tree_util.tree_map(join, *outs))


def _to_device(tree):
    """``tree`` with its numpy array leaves put on the default device in one transfer."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    where = [i for i, x in enumerate(leaves) if isinstance(x, np.ndarray)]
    for i, x in zip(where, jax.device_put([leaves[i] for i in where]), strict=True):
        leaves[i] = x
    return jax.tree_util.tree_unflatten(treedef, leaves)
