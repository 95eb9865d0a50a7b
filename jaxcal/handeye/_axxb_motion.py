"""AX = XB refinement on motion pairs with the least-squares driver.

One joint 6-residual per motion, ``[Log(R_B^T R_X^T R_A R_X) / s_R, (R_A t_X + t_A - R_X t_B - t_X) / s_t]``
(:func:`_motions.motion_residuals`), ``X`` updated on the right; the scales come from the caller or
from the residuals (at the closed-form start, then again at the first optimum), so the rotation and
translation rows are weighted by their own noise rather than by the length unit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..lie import _se3 as se3
from ..solve import Pose, least_squares
from ..solve import _status
from . import _axxb_stats as stats
from . import _motions as mo

NUM_PARAMS = 6


def residual_fn(x, m):
    """Residual function of the driver: ``x = {"X": Pose}``, ``args`` the :class:`_motions.Motions`."""
    return mo.motion_residuals(x["X"].T, m)


def weights(X, m, mask, noise, noise_known: bool, robust_scale: bool):
    """``(M, 6)`` residual weights from the given noise or the residuals at ``X``."""
    n = m.qA.shape[0]
    if noise_known:
        return mo.block_weights(noise[0], noise[1], n, mask)
    res = mo.motion_residuals(X, m)
    s_r, s_t = mo.noise_scale(res, mask, robust_scale, NUM_PARAMS, mo.length_scale(m.tA, m.tB))
    return jax.lax.stop_gradient(mo.block_weights(s_r, s_t, n, mask))


def refine(m, X0, mask, noise, *, noise_known: bool, robust=None, robust_threshold=None,
           robust_scale: bool = False):
    """Two driver solves (one with known noise); returns ``(X, wts, steps, converged, robust_w)``."""
    m_c = jax.lax.stop_gradient(m)
    X = jax.lax.stop_gradient(X0)
    n_stages = 1 if noise_known else 2
    steps = jnp.array(0, jnp.int32)
    robust_scale = robust_scale or robust is not None
    for k in range(n_stages):
        wts = weights(X, m_c, mask, noise, noise_known, robust_scale)
        last = k == n_stages - 1
        sol = least_squares(
            residual_fn, {"X": Pose(X)}, m if last else m_c, method="gn", weights=wts,
            robust=robust, robust_threshold=robust_threshold,
        )
        X = sol.x["X"]
        steps = steps + sol.num_steps.astype(jnp.int32)
    converged = sol.status_code != _status.MAX_STEPS
    return X, wts, steps, converged, jax.lax.stop_gradient(sol.robust_weights)


def statistics(X, m, wts, mask, noise_known: bool):
    """Covariance (6x6), rank, condition, ``s^2`` and residual RMS of the motion residuals at ``X``.

    The covariance treats the motions as independent: right for disjoint motions, optimistic for
    all pairs of one pose set (each pose enters many pairs); ``hand_eye(method="lm")`` has the
    honest one.
    """
    f = lambda d: (mo.motion_residuals(X @ se3.exp(d), m) * wts).ravel()  # noqa: E731
    z = jnp.zeros(NUM_PARAMS, X.dtype)
    J = jax.jacfwd(f)(z)
    rw = f(z)
    info = J.T @ J
    dof = jnp.maximum(6.0 * jnp.sum(mask) - NUM_PARAMS, 1.0)
    s2 = jnp.array(1.0, X.dtype) if noise_known else jnp.sum(rw * rw) / dof
    cov, std, rank, cond = stats.covariance(info, s2)
    rms_r, rms_t = stats.rms_rotation_translation(mo.motion_residuals(X, m), mask)
    return cov, std, rank, cond, s2, rms_r, rms_t
