"""Covariance, rank and conditioning from an information matrix (shared by the AX=XB solvers)."""

from __future__ import annotations

import jax.numpy as jnp

from .. import _linalg as la

RANK_TOL = 1e-9


def marginal_information(info, k: int = 6):
    """Information of the first ``k`` parameters with the others marginalised out: the Schur
    complement ``H_aa - H_ab H_bb^-1 H_ba`` (its inverse is the ``k x k`` block of ``H^-1``)."""
    if info.shape[0] == k:
        return info
    Haa, Hab, Hbb = info[:k, :k], info[:k, k:], info[k:, k:]
    S = Haa - Hab @ la.spd_solve(Hbb, Hab.T)
    return 0.5 * (S + S.T)


def covariance(info, s2, rank_tol: float = RANK_TOL):
    """``(cov, std, rank, condition)`` of ``s2 * info^-1``, as the least-squares driver reports them:
    eigenvalues below ``rank_tol * max`` count as undetermined, and every parameter with weight on an
    undetermined direction gets infinite variance (an honest answer instead of a pseudo-inverse's
    silent zero)."""
    p = info.shape[0]
    evals, evecs = la.eigh(info)
    lam_max = jnp.maximum(evals[-1], 1e-300)
    good = evals > rank_tol * lam_max
    rank = jnp.sum(good).astype(jnp.int32)
    inv = jnp.where(good, 1.0 / jnp.where(good, evals, 1.0), 0.0)
    cov = s2 * (evecs * inv) @ evecs.T
    undetermined = jnp.sum(jnp.where(good, 0.0, evecs**2), axis=-1) > 1e-6
    diag = jnp.where(undetermined, jnp.inf, jnp.diagonal(cov))
    cov = cov.at[jnp.diag_indices(p)].set(diag)
    condition = jnp.where(rank == p, evals[-1] / jnp.where(rank == p, evals[0], 1.0), jnp.inf)
    return cov, jnp.sqrt(diag), rank, condition


def rms_rotation_translation(res, mask):
    """RMS of the rotation-residual angle and of the translation-residual length over ``mask``."""
    m = mask.astype(res.dtype)
    n = jnp.maximum(jnp.sum(m), 1.0)
    rr = jnp.sqrt(jnp.sum(m * jnp.sum(res[:, :3] ** 2, -1)) / n)
    rt = jnp.sqrt(jnp.sum(m * jnp.sum(res[:, 3:] ** 2, -1)) / n)
    return rr, rt
