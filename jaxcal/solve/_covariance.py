"""``s^2 (J^T J)^-1`` with honest undetermined directions: the one covariance rule every solver
reports."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import _linalg as la
from .._branch import cond_any

RANK_TOL = 1e-12


def covariance_from_information(info, s2, rank_tol: float = RANK_TOL):
    """``(cov, std, rank, condition)`` of ``s2 * info^+`` for a symmetric ``(p, p)`` information
    matrix.

    The rank is judged on the unit-scaled information ``D^-1 info D^-1`` (``D = sqrt(diag(info))``),
    so that units (radians beside millimetres or metres) do not decide what counts as determined:
    its eigenvalues below ``rank_tol`` times the largest count as undetermined, and every parameter
    with weight on an undetermined direction (or that nothing depends on) gets infinite variance
    (an honest answer instead of the pseudo-inverse's silent zero). ``condition`` is that of the
    scaled matrix, ``inf`` when the rank is short. Plain-jnp eigen-decomposition up to ``p = 40``
    (no batched LAPACK, see :mod:`jaxcal._linalg`).
    """
    p = info.shape[0]
    d = jnp.diagonal(info)
    seen = d > 1e-300
    scale = jnp.where(seen, jnp.sqrt(jnp.where(seen, d, 1.0)), 1.0)
    scaled = info / scale[:, None] / scale[None, :]
    scaled = jnp.where(seen[:, None] & seen[None, :], scaled, 0.0)
    # Rank, condition and the projector onto the determined subspace carry no gradient. The common,
    # full-rank case is decided without an eigen-decomposition: the extreme eigenvalues of S and of
    # S^-1 by repeated squaring (Rayleigh quotients of their top eigenvectors; 8 squarings put them
    # within 0.1 %, enough for a condition number and a rank test at 1e-12); only matrices that
    # are (nearly) singular go through the Jacobi eigen-solver.
    fixed = jax.lax.stop_gradient(scaled)
    eye = jnp.eye(p, dtype=info.dtype)
    # The inverse of the full-rank matrix, reused as the covariance's (no ridge: a singular matrix
    # gives a non-finite factor, which the rank test below reads as deficient).
    fixed_inv = la.cho_solve_looped(la.cholesky_looped(fixed), eye)
    lam_max = _top_eigenvalue(fixed)
    lam_min = 1.0 / jnp.maximum(_top_eigenvalue(fixed_inv), 1e-300)
    full = (
        jnp.all(seen)
        & jnp.all(jnp.isfinite(fixed_inv))
        & jnp.isfinite(lam_min)
        & (lam_min > rank_tol * lam_max)
    )
    fixed_inv = jnp.where(full, fixed_inv, eye)  # finite everywhere (both branches may run)

    def deficient(fixed, seen, rank_tol, full):
        # Batched after tracing (the driver is jitted inside the caller's vmap), both branches run
        # for every problem: a full-rank one enters the adaptive sweep diagonal and leaves at once.
        fixed = jnp.where(full, jnp.diag(jnp.diagonal(fixed)), fixed)
        evals, evecs = la.eigh(fixed, adaptive=True) if p <= 40 else jnp.linalg.eigh(fixed)
        good = evals > rank_tol * jnp.maximum(evals[-1], 1e-300)
        basis = jnp.where(good[None, :], evecs, 0.0)
        undetermined = (jnp.sum(jnp.where(good, 0.0, evecs**2), axis=-1) > 1e-6) | ~seen
        return jnp.sum(good), basis @ basis.T, undetermined

    def determined(fixed, seen, rank_tol, full):
        del fixed, rank_tol, full
        return jnp.array(p), jnp.eye(p, dtype=info.dtype), jnp.zeros_like(seen)

    rank, proj, undetermined = cond_any(~full, deficient, determined, fixed, seen, rank_tol, full)

    def projected(scaled, proj, fixed_inv):
        # The inverse on the determined subspace, P (P S P + I - P)^-1 P with the projector P held
        # fixed, by Cholesky: smooth, so the reported 1-sigma is differentiable.
        del fixed_inv
        inner = proj @ scaled @ proj + (eye - proj)
        inv = la.cho_solve_looped(la.cholesky_looped(0.5 * (inner + inner.T)), eye)
        return proj @ inv @ proj

    def inverse(scaled, proj, fixed_inv):
        del proj
        return _inverse_of(scaled, fixed_inv)

    inv = cond_any(~full, projected, inverse, scaled, proj, fixed_inv)
    # An unknown noise level (s2 = inf: no redundancy) leaves every entry unknown, not inf * 0.
    cov = jnp.where(jnp.isinf(s2), jnp.inf, s2 * inv / scale[:, None] / scale[None, :])
    diag = jnp.where(undetermined, jnp.inf, jnp.diagonal(cov))
    cov = cov.at[jnp.diag_indices(p)].set(diag)
    condition = jnp.where(full, lam_max / jnp.maximum(lam_min, 1e-300), jnp.inf)
    return cov, jnp.sqrt(diag), rank, condition


@jax.custom_jvp
def _inverse_of(S, S_inv):
    """``S_inv``, the inverse of ``S`` computed already, differentiable as ``S^-1`` (to every
    order: ``d(S^-1) = -S^-1 dS S^-1``, written with this function's own output)."""
    del S
    return S_inv


@_inverse_of.defjvp
def _inverse_of_jvp(primals, tangents):
    S, S_inv = primals
    dS, _ = tangents
    out = _inverse_of(S, S_inv)
    return out, -out @ dS @ out


def _top_eigenvalue(S):
    """Largest eigenvalue of a symmetric positive semi-definite ``S`` (Rayleigh quotient of its top
    eigenvector by repeated squaring, :func:`jaxcal._linalg.top_eigenvector`)."""
    v = la.top_eigenvector(S, squarings=8)
    return v @ (S @ v)
