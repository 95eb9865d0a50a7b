"""Robust losses as iteratively-reweighted least squares (IRLS) weights on residual blocks."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

ROBUST_LOSSES = ("huber", "cauchy")

# Standard tuning constants for 95 % efficiency under Gaussian noise (Huber 1964; Holland & Welsch
# 1977).
DEFAULT_SCALE = {"huber": 1.345, "cauchy": 2.3849}


# Up to this many values a median is taken by counting ranks (n^2 comparisons, elementwise and
# vectorised); beyond it by sorting.
RANK_MEDIAN_MAX = 64


def nanmedian(x: Array) -> Array:
    """``jnp.nanmedian(x, axis=0)`` of ``x`` ``(n, ...)``: the median over the first axis of the
    values that are not NaN (the mean of the two middle ones for an even count; NaN where none
    is).

    For ``n <= RANK_MEDIAN_MAX`` it counts each value's rank among the others instead of sorting:
    XLA:CPU sorts through a comparator call per comparison, which under ``vmap`` over a thousand
    hand-eye problems cost ~20 us per problem for two 20-value medians of 6 columns (the default
    outlier screen); the counts are plain vectorised arithmetic.
    """
    x = jnp.asarray(x)
    n = x.shape[0]
    if n > RANK_MEDIAN_MAX:
        return jnp.nanmedian(x, axis=0)
    ok = ~jnp.isnan(x)
    xs = jnp.where(ok, x, 0.0)
    # less[i] / leq[i]: how many valid values are below / at most value i (i ranges over axis 0).
    below = (xs[None] < xs[:, None]) & ok[None]
    atmost = (xs[None] <= xs[:, None]) & ok[None]
    less, leq = jnp.sum(below, 1), jnp.sum(atmost, 1)
    m = jnp.sum(ok, 0)

    def order_statistic(r):  # the value of 0-based rank r among the valid ones
        hit = ok & (less <= r) & (r < leq)
        return jnp.max(jnp.where(hit, xs, -jnp.inf), 0)

    lo, hi = order_statistic((m - 1) // 2), order_statistic(m // 2)
    return jnp.where(m > 0, 0.5 * (lo + hi), jnp.nan)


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
