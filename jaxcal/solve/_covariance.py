"""``s^2 (J^T J)^-1`` with honest undetermined directions: the one covariance rule every solver reports."""

from __future__ import annotations

import jax.numpy as jnp

from .. import _linalg as la

RANK_TOL = 1e-9


def covariance_from_information(info, s2, rank_tol: float = RANK_TOL):
    """``(cov, std, rank, condition)`` of ``s2 * info^+`` for a symmetric ``(p, p)`` information matrix.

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
    evals, evecs = la.eigh(scaled) if p <= 40 else jnp.linalg.eigh(scaled)
    good = evals > rank_tol * jnp.maximum(evals[-1], 1e-300)
    rank = jnp.sum(good)
    inv = jnp.where(good, 1.0 / jnp.where(good, evals, 1.0), 0.0)
    cov = s2 * ((evecs * inv) @ evecs.T) / scale[:, None] / scale[None, :]
    undetermined = (jnp.sum(jnp.where(good, 0.0, evecs**2), axis=-1) > 1e-6) | ~seen
    diag = jnp.where(undetermined, jnp.inf, jnp.diagonal(cov))
    cov = cov.at[jnp.diag_indices(p)].set(diag)
    condition = jnp.where(rank == p, evals[-1] / jnp.where(rank == p, evals[0], 1.0), jnp.inf)
    return cov, jnp.sqrt(diag), rank, condition
