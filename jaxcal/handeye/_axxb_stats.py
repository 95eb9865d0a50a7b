"""Covariance, rank and conditioning from an information matrix (shared by the AX=XB solvers)."""

from __future__ import annotations

import jax.numpy as jnp

from .. import _linalg as la
from ..solve._covariance import RANK_TOL, covariance_from_information


def marginal_information(info, k: int = 6):
    """Information of the first ``k`` parameters with the others marginalised out: the Schur
    complement ``H_aa - H_ab H_bb^-1 H_ba`` (its inverse is the ``k x k`` block of ``H^-1``)."""
    if info.shape[0] == k:
        return info
    Haa, Hab, Hbb = info[:k, :k], info[:k, k:], info[k:, k:]
    S = Haa - Hab @ la.spd_solve(Hbb, Hab.T)
    return 0.5 * (S + S.T)


def covariance(info, s2, rank_tol: float = RANK_TOL):
    """``(cov, std, rank, condition)`` of ``s2 * info^-1`` by the driver's rule
    (:func:`jaxcal.solve._covariance.covariance_from_information`), rank as ``int32``."""
    cov, std, rank, condition = covariance_from_information(info, s2, rank_tol)
    return cov, std, rank.astype(jnp.int32), condition


def rms_rotation_translation(res, mask):
    """RMS of the rotation-residual angle and of the translation-residual length over ``mask``."""
    m = mask.astype(res.dtype)
    n = jnp.maximum(jnp.sum(m), 1.0)
    rr = jnp.sqrt(jnp.sum(m * jnp.sum(res[:, :3] ** 2, -1)) / n)
    rt = jnp.sqrt(jnp.sum(m * jnp.sum(res[:, 3:] ** 2, -1)) / n)
    return rr, rt
