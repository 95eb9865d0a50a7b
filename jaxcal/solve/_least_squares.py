"""The one manifold least-squares driver every calibration problem uses (optimistix underneath)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .. import _checks
from . import _manifold, _robust, _status
from ._covariance import covariance_from_information
from ._linear_solver import DenseQR
from ._solution import Solution

_METHODS = ("lm", "gn")


def _solver(method: str, rtol: float, atol: float):
    # Householder QR in plain jnp: p <= 18 here, and LAPACK's batched CPU kernels
    # can deadlock under vmap (jaxcal._linalg).
    if method == "lm":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=DenseQR())
    if method == "gn":
        return optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=DenseQR())
    raise ValueError(f"method must be one of {_METHODS}, got {method!r}")


def least_squares(
    residual_fn: Callable[[Any, Any], jax.Array],
    x0,
    args=None,
    *,
    method: str = "lm",
    weights=None,
    noise: str = "estimate",
    robust: str | None = None,
    robust_threshold: float | None = None,
    irls_steps: int = 4,
    recentre: int = 1,
    max_steps: int = 64,
    rtol: float = 1e-10,
    atol: float = 1e-12,
    rank_tol: float = 1e-9,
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
        weights: multiplies the residuals (broadcast to their shape), e.g. ``1/sigma`` per component.
        noise: ``"estimate"`` scales the covariance by ``s^2 = |r|^2/(m - p)``; ``"known"`` takes the
            weighted residuals as whitened (unit variance), so ``s^2 = 1`` and ``cov = (J^T J)^-1``.
        robust: ``None``, ``"huber"`` or ``"cauchy"``, by IRLS on residual blocks (``irls_steps``
            reweightings). ``robust_threshold`` is in weighted-residual units per component; by default
            the standard constant times a robust (median) scale of the residuals. The implicit
            gradient treats the final IRLS weights as constants.
        recentre: extra solves re-centred at the previous solution before the final one, so large
            initial corrections converge in a well-conditioned chart.
        max_steps: optimiser steps per stage. ``rtol``/``atol``: optimistix tolerances.
        rank_tol: eigenvalues of ``J^T J`` below ``rank_tol * max`` count as undetermined.
        unit: length unit, used only by :meth:`Solution.summary`.

    Returns:
        :class:`Solution`. Eagerly, bad input raises ``ValueError``; under ``jit``/``vmap`` problems are
        reported in ``status_code`` instead.
    """
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    if noise not in ("estimate", "known"):
        raise ValueError(f"noise must be 'estimate' or 'known', got {noise!r}")
    if robust is not None and robust not in _robust.ROBUST_LOSSES:
        raise ValueError(f"robust must be None or one of {_robust.ROBUST_LOSSES}, got {robust!r}")

    names = tuple(_manifold.leaf_names(x0))
    dims = tuple(_manifold.leaf_dims(x0))
    kinds = tuple("pose" if isinstance(leaf, _manifold.Pose) else "vector" for leaf in _manifold.leaves(x0))
    p = sum(dims)
    eager = not _checks.is_traced(x0, args, weights)
    if eager:
        for name, leaf in zip(names, _manifold.leaves(x0)):
            if isinstance(leaf, _manifold.Pose):
                _checks.check_poses(f"initial guess {name}", leaf.T)
            else:
                _checks.check_finite(f"initial guess {name}", leaf)
        if weights is not None:
            _checks.check_finite("weights", weights)

    opts = _Options(method, noise, robust, robust_threshold, irls_steps, recentre, max_steps, rtol, atol, rank_tol)
    out_shape = jax.eval_shape(lambda x, a: jnp.asarray(residual_fn(x, a)), x0, args)
    if len(out_shape.shape) not in (1, 2):
        raise ValueError(f"residual_fn must return shape (m,) or (n_blocks, d), got {out_shape.shape}")
    m = int(np.prod(out_shape.shape))
    if eager and m < p:
        raise ValueError(f"{m} residuals cannot determine {p} unknowns: add measurements")
    sol = _solve(residual_fn, x0, args, weights, opts, names, dims, kinds, unit)
    if eager and int(sol.status_code) == _status.NONFINITE:
        raise ValueError(
            "least squares: residuals or solution not finite: check the data for NaN/inf and the "
            "residual function at the initial guess"
        )
    return sol


class _Options(NamedTuple):
    method: str
    noise: str
    robust: str | None
    robust_threshold: float | None
    irls_steps: int
    recentre: int
    max_steps: int
    rtol: float
    atol: float
    rank_tol: float


@eqx.filter_jit
def _solve(residual_fn, x0, args, weights, opts: _Options, names, dims, kinds, unit) -> Solution:
    (method, noise, robust, robust_threshold, irls_steps, recentre, max_steps, rtol, atol, rank_tol) = opts
    p = sum(dims)
    x_base = jax.lax.stop_gradient(x0)
    w = 1.0 if weights is None else jnp.asarray(weights)

    def weighted(x, data, block_w):
        r = jnp.asarray(residual_fn(x, data))
        r = r * w
        sw = jnp.sqrt(jnp.asarray(block_w))
        return r * (sw[:, None] if (r.ndim == 2 and sw.ndim == 1) else sw)

    r0 = jax.eval_shape(lambda x: weighted(x, args, 1.0), x_base)
    m = int(np.prod(r0.shape))
    n_blocks = r0.shape[0]
    block_dim = 1 if r0.ndim == 1 else r0.shape[1]

    def chart_fn(delta, chart_args):
        base, data, block_w = chart_args
        return weighted(_manifold.retract(base, delta), data, block_w).ravel()

    solver = _solver(method, rtol, atol)
    adjoint = optx.ImplicitAdjoint(linear_solver=DenseQR())
    zeros = jnp.zeros(p, dtype=jnp.result_type(float))
    block_w = jnp.ones(n_blocks, dtype=zeros.dtype)

    def robust_weights_at(x):
        r = jax.lax.stop_gradient(weighted(x, args, 1.0)).reshape(n_blocks, block_dim)
        u = jnp.linalg.norm(r, axis=-1)
        if robust_threshold is None:
            scale = _robust.robust_scale(u, block_dim)
            thr = _robust.DEFAULT_SCALE[robust] * scale * jnp.sqrt(block_dim)
        else:
            thr = robust_threshold * jnp.sqrt(block_dim)
        return _robust.irls_weights(u, robust, jnp.maximum(thr, 1e-300))

    # Stages before the last only move the chart centre (no gradient flows through them).
    n_pre = recentre + (irls_steps if robust is not None else 0)
    total_steps = jnp.array(0)
    converged = jnp.array(True)
    for stage in range(n_pre):
        if robust is not None and stage >= recentre:
            block_w = robust_weights_at(x_base)
        sol = optx.least_squares(
            chart_fn, solver, zeros, (x_base, jax.lax.stop_gradient(args), block_w),
            max_steps=max_steps, throw=False, adjoint=adjoint,
        )
        x_base = jax.lax.stop_gradient(_manifold.retract(x_base, sol.value))
        total_steps = total_steps + sol.stats["num_steps"]
    if robust is not None:
        block_w = robust_weights_at(x_base)
    block_w = jax.lax.stop_gradient(block_w)

    sol = optx.least_squares(
        chart_fn, solver, zeros, (x_base, args, block_w),
        max_steps=max_steps, throw=False, adjoint=adjoint,
    )
    total_steps = total_steps + sol.stats["num_steps"]
    converged = converged & (sol.result == optx.RESULTS.successful)
    x_hat = _manifold.retract(x_base, sol.value)

    # Covariance from the Jacobian in the chart centred at the estimate (DESIGN.md tangent order).
    def at_estimate(delta):
        return weighted(_manifold.retract(x_hat, delta), args, block_w).ravel()

    r = at_estimate(zeros)
    J = jax.jacfwd(at_estimate)(zeros)
    info = J.T @ J
    dof = m - p
    if noise == "known":
        s2 = jnp.array(1.0, dtype=r.dtype)
    else:
        # Robust weights count as data weights; a perfect fit gives s^2 = 0 and zero covariance.
        s2 = jnp.sum(r * r) / max(dof, 1)
    cov, std, rank, condition = covariance_from_information(info, s2, rank_tol)

    finite = jnp.all(jnp.isfinite(r)) & jnp.all(
        jnp.asarray([jnp.all(jnp.isfinite(jnp.asarray(leaf))) for leaf in jax.tree_util.tree_leaves(x_hat)])
    )
    code = jnp.where(
        ~finite,
        _status.NONFINITE,
        jnp.where(rank < p, _status.RANK_DEFICIENT, jnp.where(converged, _status.OK, _status.MAX_STEPS)),
    ).astype(jnp.int32)

    cost = 0.5 * jnp.sum(r * r)
    return Solution(
        x=_manifold.unwrap(x_hat),
        covariance=cov,
        std=std,
        information=info,
        residuals=r.reshape(r0.shape),
        cost=cost,
        rms=jnp.sqrt(jnp.sum(r * r) / m),
        noise_variance=s2,
        dof=dof,
        num_steps=total_steps,
        rank=rank,
        condition=condition,
        robust_weights=block_w,
        status_code=code,
        names=names,
        dims=dims,
        kinds=kinds,
        unit=unit,
    )


def raise_for_status(sol: Solution, what: str = "solve") -> Solution:
    """Eager helper: raise ``ValueError`` with the status message unless the solve is ok."""
    code = np.asarray(sol.status_code)
    if code.ndim == 0 and int(code) not in (_status.OK,):
        raise ValueError(f"{what}: {_status.message(code)}")
    return sol
