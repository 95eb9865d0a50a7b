"""Vectorised Monte-Carlo noise sweeps: every trial of a noise level solved in one compiled call,
chunked to bound memory and sharded across all local devices."""

from __future__ import annotations

import concurrent.futures
import contextlib
import functools
import sys
import time
from collections.abc import Callable, Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from jaxtyping import Array, Float, Int

from .. import _checks, _compile
from ..lie import _se3 as se3
from ..solve import _status


class Sweep(eqx.Module):
    """Tidy results of :func:`monte_carlo` for one solver.

    Attributes (``L`` noise levels x ``T`` trials):
        noise_levels: ``(L,)`` the swept noise scale (whatever the problem generator takes).
        tangent_error: ``(L, T, 6)`` right-tangent error ``log(X_true^-1 X_hat)``, [rot (rad),
        trans]. std: ``(L, T, 6)`` the solver's reported 1-sigma in the same coordinates (nan if
        none). rotation_error: ``(L, T)`` rotation angle of ``R_true^T R_hat`` (rad).
        translation_error: ``(L, T)`` ``|t_hat - t_true|`` (data's length unit).
        status: ``(L, T)`` status codes.
        name: the solver's name.
    """

    noise_levels: Float[Array, " L"]
    tangent_error: Float[Array, "L T 6"]
    std: Float[Array, "L T 6"]
    rotation_error: Float[Array, "L T"]
    translation_error: Float[Array, "L T"]
    status: Int[Array, "L T"]
    name: str = eqx.field(static=True, default="")

    def ok(self) -> np.ndarray:
        return np.asarray(self.status) == _status.OK

    def coverage(self) -> np.ndarray:
        """``(L, 6)`` fraction of ok trials whose error lies within the reported 1-sigma, per degree
        of freedom (nominal 0.683 for a correct Gaussian covariance)."""
        e, s, ok = np.abs(np.asarray(self.tangent_error)), np.asarray(self.std), self.ok()
        inside = (e <= s) & ok[..., None]
        return inside.sum(1) / np.maximum(ok.sum(1), 1)[:, None]

    def std_ratio(self) -> np.ndarray:
        """``(L, 6)`` RMS reported 1-sigma over the empirical RMS error (1 is ideal)."""
        ok = self.ok()[..., None]
        e2 = np.where(ok, np.asarray(self.tangent_error) ** 2, 0.0).sum(1)
        s2 = np.where(ok, np.asarray(self.std) ** 2, 0.0).sum(1)
        return np.sqrt(s2 / np.maximum(e2, 1e-300))

    def table(self, unit: str = "") -> str:
        """Median errors, reported 1-sigma (median norm) and coverage per noise level."""
        u = f" {unit}" if unit else ""
        lines = [
            f"{self.name or 'solver'}: noise | median rot err (deg) | median trans err{u} | "
            f"coverage rot / trans | ok"
        ]
        cov = self.coverage()
        has_std = np.isfinite(np.asarray(self.std)).any(axis=(1, 2))
        for i, level in enumerate(np.asarray(self.noise_levels)):
            ok = self.ok()[i]
            r = (
                np.degrees(np.median(np.asarray(self.rotation_error)[i][ok]))
                if ok.any()
                else np.nan
            )
            t = np.median(np.asarray(self.translation_error)[i][ok]) if ok.any() else np.nan
            c = (
                f"{cov[i, :3].mean():.3f} / {cov[i, 3:].mean():.3f}"
                if has_std[i]
                else "  no 1-sigma "
            )
            lines.append(f"  {level:10.4g} | {r:12.5g} | {t:12.5g} | {c} | {ok.sum()}/{ok.size}")
        return "\n".join(lines)


def _default_extract(result):
    """X, its 6x6 covariance block and status from a CalibrationResult-like object."""
    X = result.X
    cov = getattr(result, "covariance", None)
    std = jnp.full(6, jnp.nan) if cov is None else jnp.sqrt(jnp.diagonal(cov)[..., :6])
    return X, std, result.status_code


def _errors(X_hat, X_true):
    e = se3.local(X_true, X_hat)
    ang, dist = se3.distance(X_true, X_hat)
    return e, ang, dist


class _Programs:
    """The two compiled programs of a sweep: ``make`` draws a chunk of problems, ``fit[name]``
    solves them with one solver and scores the answers. Apart, they compile concurrently, and each
    in less time than one program holding both (measured, 5000 hand-eye problems x 20 poses, one
    CPU: 3.3 s and 7.4-7.9 s apart, 14.4 s together). The executables are kept per chunk shape, so
    repeated sweeps reuse them.

    On CPU the solvers compile in two tiers: a quick program (traced in the compact forms,
    :func:`jaxcal._compile.compact_forms`, compiled at LLVM level 0) for a sweep of at most
    :data:`jaxcal._compile.QUICK_SWEEP_PROBLEMS` problems, and for later ones until it has solved
    :data:`~jaxcal._compile.QUICK_SWEEP_TOTAL`; the optimised one (the full forms, level 1)
    otherwise. For a sweep of a few thousand problems the compile is most of the wall time, and
    the quick tier halves it."""

    def __init__(self, problem, solvers, extract):
        cpu = _compile._on_cpu()

        def fit_one(solve, data, X_true):
            X, std, code = extract(solve(data))
            e, ang, dist = _errors(X, X_true)
            return e, std, ang, dist, code

        self.make = jax.jit(
            jax.vmap(problem, in_axes=(0, None)),
            compiler_options=_compile.SWEEP_OPTIONS if cpu else None,
        )
        # One jitted function per tier: the tiers trace different forms, and jax keeps one trace
        # per function.
        self.fit = [
            {name: jax.jit(jax.vmap(functools.partial(fit_one, solve))) for name, solve in solvers}
            for _ in range(2)
        ]
        self.tiers = (_compile.QUICK_SWEEP_OPTIONS, _compile.SWEEP_OPTIONS) if cpu else (None, None)
        self.makes: dict = {}  # spec -> (compiled make, its output shapes)
        self.compiled: dict = {}  # (spec, tier) -> {name: compiled fit}
        self.quick_problems: dict = {}  # spec -> problems solved by its quick tier so far

    def get(self, shape, dtype, level, sharding, n_problems: int, optimize: bool | None = None):
        """``(make, {name: fit})`` compiled for chunks of keys of ``shape`` and ``dtype``, for a
        sweep of ``n_problems`` (the tier: ``optimize``, or by the rule above when ``None``).
        Everything is traced first (tracing is Python, and a compile beside it on a 2-core CPU
        slowed it by a third, 2.7 -> 3.7 s), then the programs compile concurrently."""
        spec = (shape, dtype, sharding)
        used = self.quick_problems.get(spec, 0)
        if optimize is None:
            optimize = (
                (spec, 1) in self.compiled
                or n_problems > _compile.QUICK_SWEEP_PROBLEMS
                or used + n_problems > _compile.QUICK_SWEEP_TOTAL
            )
        tier = 1 if (optimize or self.tiers[0] is None) else 0
        if (spec, tier) not in self.compiled:
            with concurrent.futures.ThreadPoolExecutor(len(self.fit[tier]) + 1) as pool:
                make = None
                if spec not in self.makes:
                    k = jax.ShapeDtypeStruct(shape, dtype, sharding=sharding)
                    lv = jax.ShapeDtypeStruct(
                        (), jnp.asarray(level).dtype, sharding=_replicated(sharding)
                    )
                    lowered_make = self.make.lower(k, lv)
                    out = jax.tree_util.tree_map(
                        lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=sharding),
                        lowered_make.out_info,
                    )
                else:
                    out = self.makes[spec][1]
                # (Tier 0 exists only on CPU, where the quick tier is defined.)
                with _compile.compact_forms() if tier == 0 else contextlib.nullcontext():
                    lowered = {name: fn.lower(*out) for name, fn in self.fit[tier].items()}
                if spec not in self.makes:
                    make = pool.submit(lowered_make.compile)
                fits = {
                    name: pool.submit(low.compile, self.tiers[tier])
                    for name, low in lowered.items()
                }
                if make is not None:
                    self.makes[spec] = (make.result(), out)
                self.compiled[(spec, tier)] = {name: f.result() for name, f in fits.items()}
        if tier == 0:
            self.quick_problems[spec] = used + n_problems
        return self.makes[spec][0], self.compiled[(spec, tier)]


@functools.lru_cache(maxsize=32)
def _programs(problem, solvers, extract) -> _Programs:
    """One :class:`_Programs` per (problem, solvers, extract): repeated sweeps reuse it."""
    return _Programs(problem, solvers, extract)


def _replicated(sharding: NamedSharding) -> NamedSharding:
    return NamedSharding(sharding.mesh, PartitionSpec())


def _mesh():
    devices = np.asarray(jax.local_devices())
    return Mesh(devices, ("trials",)), len(devices)


def _check_key(fn: str, key) -> None:
    """A ``jax.random`` key: a typed key (``jax.random.key``) or a raw ``uint32`` one
    (``jax.random.PRNGKey``)."""
    dtype = getattr(key, "dtype", None)
    if dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
        return
    if dtype == np.uint32 and np.ndim(key) == 1 and np.shape(key)[0] in (2, 4):
        return
    raise TypeError(
        f"{fn}: key must be a jax.random key (jax.random.PRNGKey(0) or jax.random.key(0)), "
        f"got {type(key).__name__} {key!r}"[:200]
    )


def monte_carlo(
    problem: Callable,
    noise_levels,
    n_trials: int,
    key: jax.Array,
    solver: Callable | Mapping[str, Callable],
    *,
    chunk_size: int = 1024,
    extract: Callable = _default_extract,
    progress: bool | None = None,
    optimize: bool | None = None,
) -> Sweep | dict[str, Sweep]:
    """Solve ``n_trials`` noisy problems per noise level and collect errors against the truth.

    Args:
        problem: ``(key, noise_level) -> (data, X_true)``, a pure JAX function (vmapped over keys).
        noise_levels: sequence of scalars passed to ``problem``.
        n_trials: trials per noise level (the same keys for every solver, so solvers are compared on
            identical problems).
        key: the sweep's ``jax.random`` key.
        solver: ``data -> result`` (``result.X``, ``result.covariance``, ``result.status_code``, as
            every jaxcal calibration returns), or a dict ``name -> solver`` to compare several.
        chunk_size: trials per compiled call (bounds memory); each chunk is sharded over all local
            devices along the trial axis (GPUs, several CPU devices: unchanged code). On one CPU
            device the chunks run concurrently, one per core (``JAXCAL_THREADS`` sets how many),
            and a sweep of fewer than that many chunks is cut into that many.
        extract: ``result -> (X, std (6,), status)`` for custom result types.
        progress: print a progress line to stderr (default: when stderr is a terminal).
        optimize: on CPU, compile the solvers' optimised program (``True``: traced in the full
            forms, LLVM level 1; about twice the trace and compile time, 2-3x quicker per problem)
            or the quick one (``False``: the compact forms, level 0); ``None`` (default) picks
            the quick one for sweeps of at most 30000 problems (``levels x n_trials``), while the
            quick one has solved at most 60000 in this process, and the optimised one after that.
            The answers agree to rounding.

    Returns:
        A :class:`Sweep` (or a dict of them for a dict of solvers).
    """
    n_trials = _checks.check_int("monte_carlo: n_trials", n_trials, 1)
    levels = np.atleast_1d(np.asarray(noise_levels, dtype=float))
    if levels.ndim != 1 or not np.all(np.isfinite(levels)):
        raise ValueError("noise_levels must be a finite 1-D sequence of scalars")
    if levels.size == 0:
        raise ValueError("monte_carlo: noise_levels is empty: give at least one noise level")
    _check_key("monte_carlo", key)
    solvers = dict(solver) if isinstance(solver, Mapping) else {"": solver}
    if progress is None:
        progress = sys.stderr.isatty()
    mesh, n_dev = _mesh()
    sharding = NamedSharding(mesh, PartitionSpec("trials"))
    chunk = max(n_dev, (min(chunk_size, n_trials) + n_dev - 1) // n_dev * n_dev)
    # One CPU device: the chunks run concurrently on the cores instead, one thread each (see
    # jaxcal/_compile.py: XLA's own threads parallelise these programs poorly).
    threads = _compile.workers() if (n_dev == 1 and _compile._on_cpu()) else 1
    if threads > 1:
        chunk = max(1, min(chunk, -(-n_trials // threads)))

    programs = _programs(problem, tuple(solvers.items()), extract)
    total = len(levels) * ((n_trials + chunk - 1) // chunk)
    progress_state = {"done": 0, "t0": time.perf_counter()}

    def run(compiled, keys, start, level):
        """Every solver's scores on the chunk of problems from ``keys[start:]``."""
        make, fits = compiled
        k = keys[start : start + chunk]
        n = k.shape[0]
        if n < chunk:  # pad so every call has the compiled shape; padding is dropped below
            k = jnp.concatenate([k, jnp.broadcast_to(k[-1:], (chunk - n, *k.shape[1:]))])
        level = jax.device_put(jnp.asarray(level), _replicated(sharding))
        problems = make(jax.device_put(k, sharding), level)
        # The executables were compiled for trial-sharded inputs (a no-op where already so).
        problems = jax.device_put(problems, sharding)
        res = {name: jax.device_get(fit(*problems)) for name, fit in fits.items()}
        if progress:
            progress_state["done"] += 1
            done = progress_state["done"]
            rate = done / max(time.perf_counter() - progress_state["t0"], 1e-9)
            sys.stderr.write(f"\rmonte_carlo: {done}/{total} chunks  ({rate:.2f} chunks/s)")
            sys.stderr.flush()
        return {name: [np.asarray(r)[:n] for r in v] for name, v in res.items()}

    out = {name: [[] for _ in range(5)] for name in solvers}
    # Compiled once, before any chunk runs (not once per thread), for the whole sweep's size.
    keys_of = [jax.random.split(jax.random.fold_in(key, li), n_trials) for li in range(len(levels))]
    compiled = programs.get(
        (chunk, *keys_of[0].shape[1:]),
        keys_of[0].dtype,
        levels[0],
        sharding,
        len(levels) * n_trials,
        optimize,
    )
    with concurrent.futures.ThreadPoolExecutor(threads) as pool:
        for li, level in enumerate(levels):
            keys = keys_of[li]
            parts = [
                pool.submit(run, compiled, keys, st, level) for st in range(0, n_trials, chunk)
            ]
            parts = [f.result() for f in parts]
            for name in solvers:
                for j in range(5):
                    out[name][j].append(np.concatenate([part[name][j] for part in parts]))
    if progress:
        sys.stderr.write("\n")
    sweeps = {
        name: Sweep(
            noise_levels=jnp.asarray(levels),
            tangent_error=jnp.asarray(np.stack(v[0])),
            std=jnp.asarray(np.stack(v[1])),
            rotation_error=jnp.asarray(np.stack(v[2])),
            translation_error=jnp.asarray(np.stack(v[3])),
            status=jnp.asarray(np.stack(v[4])),
            name=name,
        )
        for name, v in out.items()
    }
    return sweeps if isinstance(solver, Mapping) else sweeps[""]
