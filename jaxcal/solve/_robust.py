"""Robust losses as iteratively-reweighted least squares (IRLS) weights on residual blocks."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

ROBUST_LOSSES = ("huber", "cauchy")

# Standard tuning constants for 95 % efficiency under Gaussian noise (Huber 1964; Holland & Welsch
# 1977).
DEFAULT_SCALE = {"huber": 1.345, "cauchy": 2.3849}


def robust_scale(block_norms: Float[Array, " n"], block_dim: int) -> Float[Array, ""]:
    """Robust per-component residual scale: ``1.4826 * median(|r|)`` read off block norms.

    For ``d``-dimensional Gaussian blocks ``|r|^2 / d`` has median close to ``sigma^2`` (chi-square
    median / d is 0.45, 0.79, 0.89 for d = 1, 3, 6); dividing by ``sqrt(d)`` and correcting with the
    chi median keeps the scale consistent for every block size.
    """
    chi2_median_over_d = {1: 0.4549, 2: 0.6931, 3: 0.7888, 6: 0.8914}.get(
        block_dim, 1.0 - 2.0 / (9.0 * block_dim)
    )
    # NaN marks blocks that are not data (padding, masked measurements): left out of the median.
    med = jnp.nanmedian(block_norms**2) / block_dim
    return jnp.sqrt(med / chi2_median_over_d)


def irls_weights(block_norms: Float[Array, " n"], loss: str, threshold) -> Float[Array, " n"]:
    """IRLS weight ``w = psi(u)/u`` for each block norm ``u``; the residual is scaled by
    ``sqrt(w)``."""
    u = block_norms
    if loss == "huber":
        return jnp.where(u <= threshold, 1.0, threshold / jnp.maximum(u, 1e-300))
    if loss == "cauchy":
        return 1.0 / (1.0 + (u / threshold) ** 2)
    raise ValueError(f"robust loss must be one of {ROBUST_LOSSES}, got {loss!r}")
