"""The one manifold least-squares driver every calibration problem uses (optimistix underneath).

Every fit in jaxcal calls :func:`least_squares`. It runs ``optx.least_squares`` with
:class:`~jaxcal.solve._gauss_newton.NormalGaussNewton` (Gauss-Newton or Levenberg-Marquardt on the
normal equations) in a chart ``x = retract(x_base, delta)`` around the start, so optimistix's
``ImplicitAdjoint`` differentiates the optimum with respect to the data. Three options every family
shares live here and nowhere else:

- ``jacobian``: a closed-form Jacobian of the residual in the unknowns' right tangents; the solver
  steps with it (fast under ``vmap``), while gradients and the optimum are those of
  ``residual_fn`` itself.
- ``noise_groups``: residual columns whose noise variances are unknown (e.g. rotation and
  translation of a pose measurement): solved once with the given weights, the variances are
  estimated from the residuals there, and the problem is solved again whitened by them. Both solves
  keep their gradient, so ``jax.grad`` is the derivative of the whole estimate.
- ``robust``: Huber/Cauchy by iteratively reweighted solves on residual blocks.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .. import _checks, _linalg as la
from ..lie import _so3 as so3
from . import _manifold, _robust, _status, _variance_components
from ._covariance import RANK_TOL, covariance_from_information
from ._gauss_newton import NormalGaussNewton
from ._linear_solver import DenseQR
from ._solution import Solution

_METHODS = ("lm", "gn")
_NOISE_SCALES = ("rms", "median")
# Median of the chi distribution with 3 degrees of freedom (|r| of a 3-vector of N(0, s^2)).
_CHI3_MEDIAN = 1.5382


def least_squares(
    residual_fn: Callable[[Any, Any], jax.Array],
    x0,
    args=None,
    *,
    method: str = "lm",
    jacobian: Callable[[Any, Any], tuple[jax.Array, jax.Array]] | None = None,
    normal_equations: Callable[[Any, Any, jax.Array], tuple[jax.Array, jax.Array, jax.Array]]
    | None = None,
    weights=None,
    noise: str = "estimate",
    noise_groups: tuple[int, ...] | str | None = None,
    noise_components=None,
    noise_relative_floor=0.0,
    noise_adapt: str | None = None,
    noise_floor=0.0,
    noise_scale: str = "rms",
    noise_at: str = "optimum",
    robust: str | None = None,
    robust_threshold: float | None = None,
    irls_steps: int = 4,
    recentre: int = 1,
    max_steps: int = 64,
    rtol: float = 1e-12,
    atol: float = 1e-30,
    rank_tol: float = RANK_TOL,
    unit: str = "",
) -> Solution:
    """Minimise ``0.5 * sum(w * r(x, args))**2`` over a pytree ``x`` of poses and vectors.

    Args:
        residual_fn: ``(x, args) -> r``; ``x`` has the structure of ``x0`` with each :class:`Pose`
            kept as a ``Pose``. ``r`` is ``(m,)`` or ``(n_blocks, d)``: rows are the blocks a robust
            loss weighs together (for example the 6 residuals of one pose measurement).
        x0: initial guess: a pytree whose leaves are :class:`Pose` (updated ``T @ exp(delta)``) or
            arrays (updated additively).
        args: data (any pytree). The solution is differentiable with respect to it by the implicit
            function theorem (optimistix ``ImplicitAdjoint``); ``x0`` is not differentiated.
        method: ``"lm"`` (Levenberg-Marquardt) or ``"gn"`` (Gauss-Newton).
        jacobian: optional ``(x, args) -> (r, J)``: the unweighted residual and its Jacobian,
            shape ``r.shape + (p,)``, in the tangent coordinates of the unknowns at ``x`` (a pose's
            right perturbation ``[rotation, translation]``, in the order of ``x0``'s leaves). It
            only steers the iterations and gives the covariance; check it against ``jax.jacfwd``.
        normal_equations: optional ``(x, args, weights) -> (r, H, g)``: the unweighted residual and
            the weighted normal equations ``H = J^T W^2 J``, ``g = J^T W^2 r`` in the same tangent
            coordinates (``weights`` has the residual's shape). For residuals whose ``J^T J``
            assembles from per-measurement blocks far cheaper than from the dense Jacobian (the
            hand-eye pose residual); otherwise as ``jacobian``, which it replaces.
        weights: multiplies the residuals (broadcast to their shape), e.g. ``1/sigma`` per component
            or ``0`` for measurements left out (padding); or, for residuals ``(n_blocks, d)``,
            ``(n_blocks, d, d)`` whitening matrices ``W_k`` (weighted block ``W_k r_k``, e.g. the
            inverse Cholesky factor of a measurement's covariance; zero for a block left out).
            Differentiable.
        noise: ``"estimate"`` scales the covariance by ``s^2 = |r|^2/(m - p)``; ``"known"`` takes
        the
            weighted residuals as whitened (unit variance), so ``s^2 = 1`` and ``cov = (J^T J)^-1``.
        noise_groups: with ``noise="estimate"`` and 2-D residuals, a group index per residual column
            (e.g. ``(0, 0, 0, 1, 1, 1)``); each group's noise standard deviation is estimated at a
            first optimum (RMS with the unknowns charged to the groups in proportion, or
            ``noise_scale="median"``: the median block norm of the group / its chi median, robust to
            outliers; 3-column groups), and the final solve weighs each group by its inverse.
            ``noise_groups="full"``: a full ``d x d`` covariance of the weighted residual blocks is
            estimated instead (correlated noise, e.g. a camera pose much less certain along its
            optical axis), and the blocks are whitened by its inverse Cholesky factor. With a
            ``robust`` loss the estimate (median scale) is repeated at every IRLS stage after the
            first, so it comes from the robust estimate, not from a start pulled by outliers.
        noise_components: with ``noise_groups`` a tuple, ``(n_blocks, K, d, d)`` covariance
            components ``D_ik`` of the weighted residual blocks whose variances are estimated
            with the groups': block ``i``'s covariance is ``diag(s_g) + sum_k t_k D_ik``, e.g. the
            noise of an input pose carried into each block by its own Jacobian (``J_i J_i^T``).
            Maximum likelihood (moment start, then Fisher scoring:
            :mod:`jaxcal.solve._variance_components`), and the blocks are whitened by their own
            covariances. Estimated once (at ``noise_at``), also with a robust loss;
            ``noise_scale`` does not apply. Differentiable.
        noise_relative_floor: with ``noise_components``, each group's variance is kept above this
            fraction of its columns' mean square (and ``noise_floor``): with few blocks the
            likelihood can hand a component a whole column, leaving that column weighted by the
            component alone.
        noise_adapt: with ``noise_groups`` a tuple, let the data refine the grouping where they show
            it is wrong: ``"columns"`` gives a group's columns variances of their own where
            Bartlett's test rejects equal variances (p < 0.01), ``"full"`` also whitens by the full
            ``d x d`` covariance where the likelihood-ratio test rejects uncorrelated columns
            (p < 0.01). Estimating more variances costs efficiency when they are equal; the tests
            keep the grouping then. Not with a robust loss or ``noise_scale="median"``.
        noise_floor: per-group lower bound of those standard deviations (noise-free data then get
            finite weights; with ``"full"``, a floor on every component's standard deviation).
        noise_at: ``"optimum"`` (above), or ``"start"``: estimate the group noise from the residuals
            at ``x0`` instead, differentiably through ``x0`` (so pass a start computed from the
            data, e.g. a closed form, and its gradient flows), and solve once: half the work when
            ``x0`` is already close (the estimate only sets the groups' relative weights; the
            reported covariance is scaled by the final residuals either way).
        robust: ``None``, ``"huber"`` or ``"cauchy"``, by IRLS on residual blocks (``irls_steps``
            reweightings). ``robust_threshold`` is in weighted-residual units per component; by
            default the standard constant times a robust (median) scale of the residuals. The
            implicit gradient treats the final IRLS weights as constants.
        recentre: extra solves re-centred at the previous solution before the final one, for starts
            so far off that the chart at the start is poorly conditioned.
        max_steps: optimiser steps per solve. ``rtol``/``atol``: stop once a step's predicted cost
            decrease is below ``rtol * cost + atol``.
        rank_tol: eigenvalues of the unit-scaled ``J^T J`` below ``rank_tol * max`` count as
            undetermined (default 1e-12: a numerical statement, ~3 orders above the round-off of
            forming ``J^T J``; a direction that the data pin down only loosely, e.g. through a
            sensor part 1000x less precise than the rest, keeps its large but finite variance).
        unit: length unit, used only by :meth:`Solution.summary`.

    Returns:
        :class:`Solution`. Eagerly, bad input raises ``ValueError``; under ``jit``/``vmap`` problems
        are reported in ``status_code`` instead.
    """
    if jacobian is not None and normal_equations is not None:
        raise ValueError("give jacobian or normal_equations, not both")
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    if noise not in ("estimate", "known"):
        raise ValueError(f"noise must be 'estimate' or 'known', got {noise!r}")
    if robust is not None and robust not in _robust.ROBUST_LOSSES:
        raise ValueError(f"robust must be None or one of {_robust.ROBUST_LOSSES}, got {robust!r}")
    if noise_at not in ("optimum", "start"):
        raise ValueError(f"noise_at must be 'optimum' or 'start', got {noise_at!r}")
    if noise_scale not in _NOISE_SCALES:
        raise ValueError(f"noise_scale must be one of {_NOISE_SCALES}, got {noise_scale!r}")

    names = tuple(_manifold.leaf_names(x0))
    dims = tuple(_manifold.leaf_dims(x0))
    kinds = tuple(
        "pose" if isinstance(leaf, _manifold.Pose) else "vector" for leaf in _manifold.leaves(x0)
    )
    p = sum(dims)
    eager = not _checks.is_traced(x0, args, weights)
    if eager:
        for name, leaf in zip(names, _manifold.leaves(x0), strict=True):
            if isinstance(leaf, _manifold.Pose):
                _checks.check_poses(f"initial guess {name}", leaf.T)
            else:
                _checks.check_finite(f"initial guess {name}", leaf)
        if weights is not None:
            _checks.check_finite("weights", weights)

    out_shape = jax.eval_shape(lambda x, a: jnp.asarray(residual_fn(x, a)), x0, args)
    if len(out_shape.shape) not in (1, 2):
        raise ValueError(
            f"residual_fn must return shape (m,) or (n_blocks, d), got {out_shape.shape}"
        )
    if noise_adapt not in (None, "columns", "full"):
        raise ValueError(f"noise_adapt must be None, 'columns' or 'full', got {noise_adapt!r}")
    if noise_adapt is not None and not isinstance(noise_groups, tuple | list):
        raise ValueError("noise_adapt refines noise_groups: give them as a tuple of group indices")
    if noise_components is not None and not isinstance(noise_groups, tuple | list):
        raise ValueError("noise_components needs noise_groups: a group index per residual column")
    if isinstance(noise_groups, str):
        if noise_groups != "full" or len(out_shape.shape) != 2:
            raise ValueError(
                "noise_groups must be a group index per residual column or 'full' (2-D residuals), "
                f"got {noise_groups!r} for residuals of shape {out_shape.shape}"
            )
        if noise == "known":
            raise ValueError("noise_groups re-estimates the noise: it needs noise='estimate'")
    elif noise_groups is not None:
        noise_groups = tuple(int(g) for g in noise_groups)
        if noise_components is not None:
            want = (out_shape.shape[0], None) + out_shape.shape[1:] * 2
            got = tuple(jnp.shape(noise_components))
            if len(got) != 4 or got[0] != want[0] or got[2:] != want[2:]:
                raise ValueError(
                    f"noise_components must have shape (n_blocks, K, d, d) = "
                    f"({want[0]}, K, {want[2]}, {want[3]}), got {got}"
                )
            if noise_adapt is not None:
                raise ValueError("noise_components and noise_adapt are separate noise models")
        if len(out_shape.shape) != 2 or len(noise_groups) != out_shape.shape[1]:
            raise ValueError(
                f"noise_groups needs one group per residual column, got "
                f"{len(noise_groups)} groups for "
                f"residuals of shape {out_shape.shape}"
            )
        if noise == "known":
            raise ValueError("noise_groups re-estimates the noise: it needs noise='estimate'")
    if robust_threshold is not None:
        _checks.check_positive("least_squares: robust_threshold", robust_threshold)
    _checks.check_rank_tol("least_squares: rank_tol", rank_tol)
    max_steps = _checks.check_int("least_squares: max_steps", max_steps, 0)
    m = int(np.prod(out_shape.shape))
    if eager and m < p:
        raise ValueError(f"{m} residuals cannot determine {p} unknowns: add measurements")
    opts = _Options(
        method,
        noise,
        noise_groups,
        noise_adapt if (robust is None and noise_scale == "rms") else None,
        noise_scale,
        noise_at,
        robust,
        robust_threshold is not None,
        irls_steps,
        recentre,
        max_steps,
    )
    # The float thresholds are run-time values: a new tolerance compiles nothing new.
    tols = _Tolerances(
        *(
            _run_time(v, out_shape.dtype)
            for v in (rtol, atol, rank_tol, 0.0 if robust_threshold is None else robust_threshold)
        )
    )
    w = jnp.ones(out_shape.shape, out_shape.dtype) if weights is None else weights
    if _is_matrix_weights(w, out_shape.shape):
        if tuple(jnp.shape(w)) != out_shape.shape + out_shape.shape[-1:]:
            raise ValueError(
                f"whitening weights must have shape {out_shape.shape + out_shape.shape[-1:]}, "
                f"got {jnp.shape(w)}"
            )
    if jacobian is not None:
        normal_equations = _normal_from_jacobian(jacobian, m, p)
    sol = _solve(
        residual_fn,
        normal_equations,
        x0,
        args,
        w,
        noise_floor,
        None
        if noise_components is None
        else (noise_components, _run_time(noise_relative_floor, out_shape.dtype)),
        tols,
        opts,
        names,
        dims,
        kinds,
    )
    if unit:  # a label for summary(), set outside the compiled program
        sol = dataclasses.replace(sol, unit=unit)
    if eager and int(sol.status_code) == _status.NONFINITE:
        raise ValueError(
            "least squares: residuals or solution not finite: check the data for NaN/inf and the "
            "residual function at the initial guess"
        )
    return sol


def _run_time(value, dtype):
    """A float option as an array (traced by equinox, so a new value compiles nothing); numpy for
    plain numbers: an eager ``jnp.asarray`` would be a device dispatch of its own per call."""
    return value if isinstance(value, jax.Array) else np.asarray(value, dtype)


class _normal_from_jacobian(eqx.Module):
    """``(x, args, w) -> (r, H, g)`` from a closed-form ``(x, args) -> (r, J)``."""

    jacobian: Callable = eqx.field(static=True)
    m: int = eqx.field(static=True)
    p: int = eqx.field(static=True)

    def __call__(self, x, args, w):
        r, J = self.jacobian(x, args)
        if w.ndim == 3:  # whitening matrices per residual block
            Jw = jnp.einsum("nij,njp->nip", w, J).reshape(self.m, self.p)
            return r, Jw.T @ Jw, Jw.T @ jnp.einsum("nij,nj->ni", w, r).ravel()
        Jw = (J * w[..., None]).reshape(self.m, self.p)
        return r, Jw.T @ Jw, Jw.T @ (r * w).ravel()


def _is_matrix_weights(w, r_shape) -> bool:
    """Whether ``w`` holds a whitening matrix per residual block (``(n_blocks, d, d)``)."""
    return len(r_shape) == 2 and jnp.ndim(w) == 3


def _full_whitening(r, mask, p, robust: bool, floor):
    """``(d, d)`` inverse Cholesky factor of the covariance of residual blocks ``r`` ``(n, d)`` over
    the rows in ``mask``, with the unknowns charged to the components (``n - p / d`` rows' worth).
    ``robust``: rows beyond 3 median-scaled standard deviations are left out of the estimate."""
    n, d = r.shape
    m = mask.astype(r.dtype)
    if robust:
        u = jnp.sqrt(jnp.sum(r * r, -1))
        scale = _robust.robust_scale(jnp.where(m > 0, u, jnp.nan), d)
        m = m * (u <= 3.0 * jnp.sqrt(d) * jnp.maximum(scale, 1e-300))
    dof = jnp.maximum(jnp.sum(m) - p / d, 1.0)
    S = jnp.einsum("n,ni,nj->ij", m, r, r) / dof
    fl = jnp.broadcast_to(jnp.asarray(floor, r.dtype), (d,))
    S = S + jnp.diag(fl * fl) + 1e-300 * jnp.eye(d, dtype=r.dtype)
    return la.whitening_matrix(S)  # plain jnp: no batched LAPACK under vmap


class _Options(NamedTuple):
    method: str
    noise: str
    noise_groups: tuple[int, ...] | str | None
    noise_adapt: str | None
    noise_scale: str
    noise_at: str
    robust: str | None
    robust_threshold_given: bool
    irls_steps: int
    recentre: int
    max_steps: int


class _Tolerances(NamedTuple):
    """The driver's float thresholds, passed as (numpy or jax) arrays, not compiled into the
    program."""

    rtol: jax.Array
    atol: jax.Array
    rank_tol: jax.Array
    robust_threshold: jax.Array  # read only when _Options.robust_threshold_given


def _tangent_jacobian(x_base, delta):
    """Block-diagonal ``d(tangent at retract(x_base, delta)) / d delta``, for the solver's steps.

    For a pose it is the SE(3) right Jacobian ``Jr(d) = I - ad(d)/2 + ad(d)^2/6 + O(|d|^3)``
    (``ad(d) = [[phi^, 0], [rho^, phi^]]``), identity for vectors. The truncation only changes the
    path: the stationary points (``J^T r = 0``) are those of the exact chart, and gradients come
    from the residual itself.
    """
    blocks, offset = [], 0
    for leaf in _manifold.leaves(x_base):
        if isinstance(leaf, _manifold.Pose):
            d = delta[offset : offset + 6]
            phi, rho = so3.hat(d[:3]), so3.hat(d[3:])
            zero = jnp.zeros((3, 3), delta.dtype)
            ad = jnp.block([[phi, zero], [rho, phi]])
            blocks.append(jnp.eye(6, dtype=delta.dtype) - 0.5 * ad + (ad @ ad) / 6.0)
            offset += 6
        else:
            n = int(jnp.size(leaf))
            blocks.append(jnp.eye(n, dtype=delta.dtype))
            offset += n
    return jax.scipy.linalg.block_diag(*blocks)


def _unknown_scale(x, p, dtype):
    """``(p,)`` typical size of each tangent coordinate: 1 rad for rotations, the pose's distance
    from the origin for its translation, ``max(|v|, 1)`` for vector entries."""
    parts = []
    for leaf in _manifold.leaves(x):
        if isinstance(leaf, _manifold.Pose):
            t = jnp.sqrt(jnp.sum(leaf.T[:3, 3] ** 2))
            parts += [jnp.ones(3, dtype), jnp.full(3, jnp.maximum(t, 1e-300), dtype)]
        else:
            parts.append(jnp.maximum(jnp.abs(jnp.ravel(jnp.asarray(leaf, dtype))), 1.0))
    out = jnp.concatenate(parts)
    assert out.shape == (p,)
    return out


def _group_sigmas(r, groups, n_groups, mask, p, median, floor):
    """Per-group noise standard deviation of residuals ``r`` ``(n, d)`` over the rows in
    ``mask``."""
    g = jnp.asarray(groups)
    sig = []
    n_rows = jnp.maximum(jnp.sum(mask), 1.0)
    d = r.shape[1]
    for k in range(n_groups):
        cols = g == k
        width = jnp.sum(cols)
        sq = jnp.sum(jnp.where(cols[None, :], r * r, 0.0), -1)
        if median:
            nrm = jnp.sqrt(sq)
            med = jnp.nanmedian(jnp.where(mask > 0, nrm, jnp.nan))
            s = med / _CHI3_MEDIAN * jnp.sqrt(width / 3.0)
            s = jnp.where(jnp.isfinite(s), s, jnp.finfo(r.dtype).max)
        else:
            dof = jnp.maximum(width * n_rows - p * width / d, 1.0)
            s = jnp.sqrt(jnp.sum(mask * sq) / dof)
        sig.append(s)
    sig = jnp.stack(sig)
    return jnp.maximum(sig, jnp.broadcast_to(jnp.asarray(floor, r.dtype), sig.shape))


def _chi2_critical(k: int, z: float = 2.3263) -> float:
    """Upper ``p = 0.01`` point of chi-square with ``k`` degrees of freedom (Wilson-Hilferty)."""
    a = 2.0 / (9.0 * k)
    return k * (1.0 - a + z * np.sqrt(a)) ** 3


def _adapted(r, mask, p, groups, group_sig, floor, inv, adapt: str):
    """Inverse noise scales ``(d,)`` (or a ``(d, d)`` whitening matrix, ``adapt="full"``) refined
    from the grouped ones ``inv`` where the residuals ``r`` ``(n, d)`` reject the grouping.

    Bartlett's test of equal variances within each group: ``M = nu (k ln mean(s^2) - sum ln s_j^2)
    / (1 + (k + 1) / (3 k nu))``, chi-square with ``k - 1`` dof; for ``"full"`` the likelihood-ratio
    test of a diagonal covariance, ``-(nu - (2 d + 5) / 6) ln det(corr)``, chi-square with ``d (d -
    1) / 2`` dof (Bartlett's correction). ``nu = n - p / d`` per column.
    """
    n, d = r.shape
    m = mask.astype(r.dtype)
    nu = jnp.maximum(jnp.sum(m) - p / d, 1.0)
    fl = jnp.broadcast_to(jnp.asarray(floor, r.dtype), group_sig.shape)[jnp.asarray(groups)]
    col_var = jnp.maximum(jnp.sum(m[:, None] * r * r, 0) / nu, fl * fl)
    g = np.asarray(groups)
    out = inv
    for k in range(int(g.max()) + 1):
        cols = np.flatnonzero(g == k)
        if cols.size < 2:
            continue
        v = col_var[cols]
        kk = cols.size
        stat = nu * (kk * jnp.log(jnp.mean(v)) - jnp.sum(jnp.log(v)))
        stat = stat / (1.0 + (kk + 1) / (3.0 * kk * nu))
        split = stat > _chi2_critical(kk - 1)
        out = out.at[cols].set(jnp.where(split, 1.0 / jnp.sqrt(v), inv[cols]))
    if adapt != "full":
        return out
    S = jnp.einsum("n,ni,nj->ij", m, r, r) / nu + jnp.diag(fl * fl)
    dg = jnp.sqrt(jnp.diagonal(S))
    logdet = la.logdet_spd(S / dg[:, None] / dg[None, :])
    stat = -(nu - (2 * d + 5) / 6.0) * logdet
    full = stat > _chi2_critical(d * (d - 1) // 2)
    Wf = la.whitening_matrix(S)
    return jnp.where(full, Wf, jnp.diag(out))


def _reused(value, fn, *inputs):
    """``value``, which equals ``fn(*inputs)`` (computed already), with the derivatives of ``fn``
    at ``inputs``: ``fn`` itself runs only where the result is differentiated."""
    converted, consts = jax.closure_convert(fn, *inputs)

    @jax.custom_jvp
    def reuse(value, consts, inputs):
        del consts, inputs
        return value

    @reuse.defjvp
    def reuse_jvp(primals, tangents):
        value, consts, inputs = primals
        _, d_consts, d_inputs = tangents
        _, d_value = jax.jvp(lambda c, i: converted(*i, *c), (consts, inputs), (d_consts, d_inputs))
        return value, d_value

    return reuse(value, consts, inputs)


@eqx.filter_jit
def _solve(
    residual_fn,
    normal,
    x0,
    args,
    weights,
    noise_floor,
    noise_components,
    tols: _Tolerances,
    opts: _Options,
    names,
    dims,
    kinds,
) -> Solution:
    (
        method,
        noise,
        noise_groups,
        noise_adapt,
        noise_scale,
        noise_at,
        robust,
        robust_threshold_given,
        irls_steps,
        recentre,
        max_steps,
    ) = opts
    rtol, atol, rank_tol, robust_threshold = tols
    p = sum(dims)
    out = jax.eval_shape(lambda x: jnp.asarray(residual_fn(x, args)), x0)
    r_shape = out.shape
    n_blocks = r_shape[0]
    block_dim = 1 if len(r_shape) == 1 else r_shape[1]
    components = noise_components is not None
    matrix_w = (
        _is_matrix_weights(weights, r_shape) or "full" in (noise_groups, noise_adapt) or components
    )
    if matrix_w:
        w0 = jnp.asarray(weights, out.dtype)
        if w0.ndim != 3:  # per-component weights as diagonal whitening matrices
            w0 = jnp.broadcast_to(w0, r_shape)[:, :, None] * jnp.eye(block_dim, dtype=out.dtype)
        row_live = (jnp.max(jnp.abs(w0), (-2, -1)) > 0).astype(out.dtype)
        live = jnp.broadcast_to(row_live[:, None], r_shape)
    else:
        w0 = jnp.broadcast_to(jnp.asarray(weights, out.dtype), r_shape)
        # Rows that carry weight: padding and masked-out measurements do not count as data.
        live = (w0 != 0).astype(out.dtype)
        row_live = (jnp.max(live.reshape(n_blocks, block_dim), -1) > 0).astype(out.dtype)
    m_eff = jnp.sum(live)

    def weighted(x, data, w_all):
        r = jnp.asarray(residual_fn(x, data))
        return jnp.einsum("nij,nj->ni", w_all, r) if matrix_w else r * w_all

    def chart_fn(delta, chart_args):
        base, data, w_all = chart_args
        return weighted(_manifold.retract(base, delta), data, w_all).ravel()

    if normal is not None:

        def chart_normal(delta, chart_args):
            base, data, w_all = chart_args
            r, H, g = normal(_manifold.retract(base, delta), data, w_all)
            T = _tangent_jacobian(base, delta)
            r_w = jnp.einsum("nij,nj->ni", w_all, r) if matrix_w else r * w_all
            # H itself (the information in the point's own tangent) is kept for the covariance.
            return r_w.ravel(), T.T @ H @ T, T.T @ g, H
    else:
        chart_normal = None

    solver = NormalGaussNewton(
        rtol=rtol,
        atol=atol,
        damping=(method == "lm"),
        normal_fn=chart_normal,
        xscale=_unknown_scale(jax.lax.stop_gradient(x0), p, out.dtype),
        # chart_normal keeps the point's own (p, p) information.
        kept_struct=None if normal is None else jax.ShapeDtypeStruct((p, p), out.dtype),
    )
    adjoint = optx.ImplicitAdjoint(linear_solver=DenseQR())
    zeros = jnp.zeros(p, dtype=out.dtype)

    def run(x_base, data, w_all):
        """One optimistix solve in the chart at ``x_base`` (not differentiated: the optimum does not
        depend on the chart); returns the estimate and optimistix's solution."""
        x_base = jax.lax.stop_gradient(x_base)
        sol = optx.least_squares(
            chart_fn,
            solver,
            zeros,
            (x_base, data, w_all),
            max_steps=max_steps,
            throw=False,
            adjoint=adjoint,
        )
        return _manifold.retract(x_base, sol.value), sol

    def robust_weights_at(x, w_all):
        r = jax.lax.stop_gradient(weighted(x, args, w_all)).reshape(n_blocks, block_dim)
        u = jnp.linalg.norm(r, axis=-1)
        if not robust_threshold_given:
            scale = _robust.robust_scale(jnp.where(row_live > 0, u, jnp.nan), block_dim)
            thr = _robust.DEFAULT_SCALE[robust] * scale * jnp.sqrt(block_dim)
        else:
            thr = robust_threshold * jnp.sqrt(block_dim)
        return _robust.irls_weights(u, robust, jnp.maximum(thr, 1e-300))

    # Every stage runs the same optimistix solve (one copy in the compiled program): re-centring
    # stages and the first optimum at the caller's weights, then (noise groups) the problem whitened
    # by the noise estimated there, then (robust) IRLS reweightings, then the final solve.
    at_start = noise_groups is not None and noise_at == "start"
    n_pre = recentre + (1 if noise_groups is not None and not at_start else 0)
    n_stages = n_pre + (irls_steps if robust is not None else 0) + 1
    row_shape = (n_blocks,) + (1,) * (jnp.ndim(w0) - 1)
    robust_noise = noise_scale == "median" or robust is not None

    def whitened(x, w_g):
        del w_g
        r_w = weighted(x, args, w0).reshape(n_blocks, block_dim)
        if components:
            D, rel_floor = noise_components
            s, t = _variance_components.estimate(r_w, row_live, noise_groups, D, rel_floor)
            fl = jnp.broadcast_to(jnp.asarray(noise_floor, r_w.dtype), s.shape)
            S = _variance_components.covariances(jnp.maximum(s, fl * fl), t, noise_groups, D)
            Wi = la.whitening_matrix(S) * row_live[:, None, None]
            return jnp.einsum("nij,njk->nik", Wi, w0)
        if noise_groups == "full":
            Wf = _full_whitening(r_w, row_live, p, robust_noise, noise_floor)
            return jnp.einsum("ij,njk->nik", Wf, w0)
        sig = _group_sigmas(
            r_w,
            noise_groups,
            max(noise_groups) + 1,
            row_live,
            p,
            robust_noise,
            noise_floor,
        )
        inv = 1.0 / sig[jnp.asarray(noise_groups)]
        if noise_adapt is not None:
            inv = _adapted(r_w, row_live, p, noise_groups, sig, noise_floor, inv, noise_adapt)
        if inv.ndim == 2:  # a full whitening matrix
            return jnp.einsum("ij,njk->nik", inv, w0)
        return inv[None, :, None] * w0 if matrix_w else w0 * inv[None, :]

    def stage(k, carry):
        x, w_g, _, steps, _, _ = carry
        # The stage index is not batched (a fori_loop counter), so these conditionals stay real
        # branches under vmap: the noise is estimated once, the robust weights only when used.
        # (Variance components are estimated once, also with a robust loss.)
        reestimate = robust is not None and not components
        if noise_groups is not None and (reestimate or not at_start):
            # Estimated once where the weights start (not at the start: at the first optimum);
            # with a robust loss again at every IRLS stage after that, from the median scale at
            # the robust estimate so far: a start or first optimum pulled by outliers misjudges
            # the groups' ratio (20 % boards read flipped: Cauchy 0.39 deg against 0.10 deg with
            # the true noise).
            if not reestimate:
                refresh = k == n_pre
            else:
                refresh = k > n_pre if at_start else k >= n_pre
            w_g = jax.lax.cond(refresh, whitened, lambda x, w_g: w_g, x, w_g)
        if robust is not None:
            bw = jax.lax.cond(
                k >= n_pre, robust_weights_at, lambda x, w_g: jnp.ones(n_blocks, out.dtype), x, w_g
            )
        else:
            bw = jnp.ones(n_blocks, out.dtype)
        x_new, sol = run(x, args, w_g * jnp.sqrt(bw).reshape(row_shape))
        ok = sol.result == optx.RESULTS.successful
        last = jax.lax.stop_gradient((sol.state.r, sol.state.kept))
        return x_new, w_g, bw, steps + sol.stats["num_steps"], ok, last

    # With noise_at="start" the weights come from x0 itself, not stop-gradient'ed: its derivative
    # with respect to the data (through the caller's start) is part of the estimate's gradient.
    w_start = whitened(x0, w0) if at_start else w0
    # The final solver state's residual and information (kept by the closed-form normal equations).
    last0 = (
        jnp.zeros(out.size, out.dtype),
        jnp.zeros((p, p), out.dtype) if normal is not None else None,
    )
    init = (x0, w_start, jnp.ones(n_blocks, out.dtype), jnp.array(0), jnp.array(True), last0)
    if n_stages == 1:
        final = stage(0, init)
    else:
        final = jax.lax.fori_loop(0, n_stages, stage, init)
    x_hat, w_g, block_w, total_steps, converged, (r_last, info_last) = final
    block_w = jax.lax.stop_gradient(block_w)
    w_all = w_g * jnp.sqrt(block_w).reshape(row_shape)

    # Covariance from the Jacobian at the estimate, in its own right tangents ([rotation,
    # translation]: docs/conventions.md), differentiable too: the reported 1-sigma has a gradient
    # (study.predicted_std_sensitivity). With closed-form normal equations the solver's last
    # accepted evaluation is reused (the point returned is at most one negligible step from it):
    # they are evaluated again only for the derivative, when one is taken.
    if normal is not None:

        def evaluate(x, data, w):
            r_u, info, _ = normal(x, data, w)
            return (jnp.einsum("nij,nj->ni", w, r_u) if matrix_w else r_u * w).ravel(), info

        r, info = _reused((r_last, info_last), evaluate, x_hat, args, w_all)
    else:

        def at_estimate(delta):
            return weighted(_manifold.retract(x_hat, delta), args, w_all).ravel()

        r = at_estimate(zeros)
        J = jax.jacfwd(at_estimate)(zeros)
        info = J.T @ J
    dof = m_eff - p
    if noise == "known":
        s2 = jnp.array(1.0, dtype=r.dtype)
    else:
        # Robust weights count as data weights; a perfect fit gives s^2 = 0 and zero covariance.
        # Without redundancy (dof <= 0) the noise cannot be estimated: s^2 = inf, every variance
        # infinite (not the ~1e-14 that round-off residuals over a clamped dof gave).
        s2 = jnp.where(dof > 0, jnp.sum(r * r) / jnp.maximum(dof, 1.0), jnp.inf)
    cov, std, rank, condition = covariance_from_information(info, s2, rank_tol)

    finite = jnp.all(jnp.isfinite(r)) & jnp.all(
        jnp.asarray(
            [jnp.all(jnp.isfinite(jnp.asarray(leaf))) for leaf in jax.tree_util.tree_leaves(x_hat)]
        )
    )
    code = jnp.where(
        ~finite,
        _status.NONFINITE,
        jnp.where(
            rank < p, _status.RANK_DEFICIENT, jnp.where(converged, _status.OK, _status.MAX_STEPS)
        ),
    ).astype(jnp.int32)

    return Solution(
        x=_manifold.unwrap(x_hat),
        covariance=cov,
        std=std,
        information=info,
        residuals=r.reshape(r_shape),
        cost=0.5 * jnp.sum(r * r),
        rms=jnp.sqrt(jnp.sum(r * r) / jnp.maximum(m_eff, 1.0)),
        noise_variance=s2,
        dof=dof.astype(jnp.int32),
        num_steps=total_steps,
        rank=rank,
        condition=condition,
        robust_weights=block_w,
        weights=w_all,
        status_code=code,
        names=names,
        dims=dims,
        kinds=kinds,
    )


def unweighted_residuals(sol: Solution):
    """The residuals at the estimate before weighting, recovered from ``sol.residuals`` and
    ``sol.weights`` without evaluating the residual again (0 where a weight is 0), or ``None`` when
    the weights are whitening matrices (evaluate the residual then)."""
    if jnp.ndim(sol.weights) != jnp.ndim(sol.residuals):
        return None
    live = sol.weights > 0
    return jnp.where(live, sol.residuals / jnp.where(live, sol.weights, 1.0), 0.0)


def raise_for_status(sol: Solution, what: str = "solve") -> Solution:
    """Eager helper: raise ``ValueError`` with the status message unless the solve is ok."""
    code = np.asarray(sol.status_code)
    if code.ndim == 0 and int(code) not in (_status.OK,):
        raise ValueError(f"{what}: {_status.message(code)}")
    return sol
