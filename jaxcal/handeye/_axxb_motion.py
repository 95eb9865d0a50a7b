"""AX = XB refinement on motion pairs with the least-squares driver.

One joint 6-residual per motion, ``[Log(R_B^T R_X^T R_A R_X) / s_R, (R_A t_X + t_A - R_X t_B - t_X)
/ s_t]`` (:func:`_motions.motion_residuals`), ``X`` updated on the right; the scales come from the
caller or from the residuals (at the closed-form start, then again at the first optimum), so the
rotation and translation rows are weighted by their own noise rather than by the length unit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..lie import _se3 as se3
from ..solve import Pose, _status, least_squares
from . import _axxb_stats as stats, _motions as mo
from ._axxb_pose import NOISE_MODELS

NUM_PARAMS = 6


def residual_fn(x, m):
    """Residual function of the driver: ``x = {"X": Pose}``, ``args`` the
    :class:`_motions.Motions`."""
    return mo.motion_residuals(x["X"].T, m)


def weights(X, m, mask, noise, noise_known: bool, robust_scale: bool):
    """``(M, 6)`` residual weights from the given noise or the residuals at ``X`` (closed forms)."""
    n = m.qA.shape[0]
    if noise_known:
        return mo.block_weights(noise[0], noise[1], n, mask)
    res = mo.motion_residuals(X, m)
    s_r, s_t = mo.noise_scale(res, mask, robust_scale, NUM_PARAMS, mo.length_scale(m.tA, m.tB))
    return mo.block_weights(s_r, s_t, n, mask)


def refine(
    m,
    X0,
    mask,
    noise,
    *,
    noise_known: bool,
    robust=None,
    robust_threshold=None,
    robust_scale: bool = False,
    noise_model: str = "isotropic",
    method: str = "lm",
):
    """One driver solve; returns ``(X, wts, steps, converged, robust_w)`` (``wts`` the final
    residual multipliers, robust weights included). Without known noise the
    driver estimates the rotation and translation noise at a first optimum (weighted by the data's
    length scale) and solves again whitened by them."""
    n = m.qA.shape[0]
    scale = mo.length_scale(m.tA, m.tB)
    groups, adapt = NOISE_MODELS.get(noise_model, NOISE_MODELS["isotropic"])
    if noise_known:
        w = mo.block_weights(noise[0], noise[1], n, mask)
        kw = dict(noise="known")
    else:
        w = mo.block_weights(jnp.asarray(1.0, scale.dtype), scale, n, mask)
        kw = dict(
            noise="estimate",
            # Per component of the motion residual (B's frame), a 6x6 covariance, or isotropic.
            noise_groups=groups,
            noise_adapt=adapt,
            noise_floor=jnp.full(6 if groups == "full" else max(groups) + 1, 1e-9, scale.dtype),
            noise_scale="median" if (robust_scale or robust is not None) else "rms",
        )
    sol = least_squares(
        residual_fn,
        {"X": Pose(X0)},
        m,
        method=method,
        weights=w,
        robust=robust,
        recentre=0,
        robust_threshold=robust_threshold,
        **kw,
    )
    converged = sol.status_code != _status.MAX_STEPS
    rw = jax.lax.stop_gradient(sol.robust_weights)
    return sol.x["X"], sol.weights, sol.num_steps.astype(jnp.int32), converged, rw


def statistics(X, m, wts, mask, noise_known: bool):
    """Covariance (6x6), rank, condition, ``s^2`` and residual RMS of the motion residuals at ``X``.

    The covariance treats the motions as independent: right for disjoint motions, optimistic for
    all pairs of one pose set (each pose enters many pairs); ``hand_eye(method="lm")`` has the
    honest one.
    """

    def f(d):
        r = mo.motion_residuals(X @ se3.exp(d), m)
        return (jnp.einsum("nij,nj->ni", wts, r) if wts.ndim == 3 else r * wts).ravel()

    z = jnp.zeros(NUM_PARAMS, X.dtype)
    J = jax.jacfwd(f)(z)
    rw = f(z)
    info = J.T @ J
    dof = jnp.maximum(6.0 * jnp.sum(mask) - NUM_PARAMS, 1.0)
    s2 = jnp.array(1.0, X.dtype) if noise_known else jnp.sum(rw * rw) / dof
    cov, std, rank, cond = stats.covariance(info, s2)
    rms_r, rms_t = stats.rms_rotation_translation(mo.motion_residuals(X, m), mask)
    return cov, std, rank, cond, s2, rms_r, rms_t
