"""Outlier rejection for AX = XB by random minimal samples (fixed shapes: jit/vmap safe).

A hypothesis is Park's closed form on 2 motions whose rotation axes are not parallel (both rotating
more than ``min_angle``, axes at least ``min_axis_angle`` apart); from poses, the 2 motions share a
random first pose. Every measurement gets a rotation and a translation error under each hypothesis.
With a caller-given threshold ``(rotation_rad, translation)`` the hypothesis with the best truncated
(MSAC) score wins and a measurement is an inlier when both errors are below it. Without one, the
least-median criterion picks the hypothesis and the threshold is ``3.5 sigma`` (about the 99.5 %
point of a 3-d Gaussian norm) from the median errors. The caller refits on the inliers and
reclassifies with :func:`reclassify` at the refined estimate.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import _axxb_closed as cf, _motions as mo

K_SIGMA = 3.5


def _sample_ok(m2, min_angle, min_axis_angle):
    """Both motions rotate enough and their axes are not parallel."""
    q = m2.qA
    v = q[:, 1:]
    s = jnp.linalg.norm(v, axis=-1)
    ang = 2.0 * jnp.arctan2(s, q[:, 0])
    n = v / jnp.where(s > 0, s, 1.0)[:, None]
    sin_between = jnp.linalg.norm(jnp.cross(n[0], n[1]))
    return (ang.min() >= min_angle) & (sin_between >= jnp.sin(min_axis_angle))


def _norms(res):
    return jnp.linalg.norm(res[..., :3], axis=-1), jnp.linalg.norm(res[..., 3:], axis=-1)


def consensus(e_r, e_t, valid, threshold):
    """Inlier mask ``(N,)`` from the errors ``(K, N)`` of ``K`` hypotheses (see module doc)."""
    big = jnp.finfo(e_r.dtype).max
    if threshold is not None:
        tr, tt = threshold[0], threshold[1]
        score = jnp.sum(jnp.minimum((e_r / tr) ** 2, 1.0) + jnp.minimum((e_t / tt) ** 2, 1.0), -1)
        best = jnp.argmin(jnp.where(valid, score, big))
        return (e_r[best] < tr) & (e_t[best] < tt)
    med_r = jnp.median(e_r, -1)
    med_t = jnp.median(e_t, -1)
    # Unit-free combination: each error relative to its typical size over the valid hypotheses.
    nan = jnp.nan
    s_r = jnp.maximum(jnp.nanmedian(jnp.where(valid, med_r, nan)), 1e-300)
    s_t = jnp.maximum(jnp.nanmedian(jnp.where(valid, med_t, nan)), 1e-300)
    score = jnp.median((e_r / s_r) ** 2 + (e_t / s_t) ** 2, -1)
    best = jnp.argmin(jnp.where(valid, score, big))
    sig_r = med_r[best] / mo.CHI3_MEDIAN
    sig_t = med_t[best] / mo.CHI3_MEDIAN
    return (e_r[best] <= K_SIGMA * sig_r) & (e_t[best] <= K_SIGMA * sig_t)


def reclassify(res, mask, threshold, length_scale):
    """Inliers at a refined estimate: errors below the given threshold, or below ``3.5 sigma`` with
    ``sigma`` the median-based scale of the current inliers' residuals ``(N, 6)``."""
    e_r, e_t = _norms(res)
    if threshold is not None:
        return (e_r < threshold[0]) & (e_t < threshold[1])
    s_r, s_t = mo.noise_scale(res, mask, True, 0, length_scale)
    return (e_r <= K_SIGMA * s_r) & (e_t <= K_SIGMA * s_t)


def from_poses(G, C, key, iterations, min_angle, min_axis_angle, threshold):
    """Inlier mask over the poses of ``G_i X C_i = Y``."""
    n = G.shape[0]
    keys = jax.random.split(key, iterations)
    idx = jax.vmap(lambda k: jax.random.choice(k, n, (3,), replace=False))(keys)

    def hypothesis(ix):
        Gs, Cs = G[ix], C[ix]
        m2 = mo.from_poses(Gs, Cs, jnp.array([0, 0]), jnp.array([1, 2]))
        X = cf.park_unaligned(m2, jnp.ones(2, G.dtype))
        Y = Gs[0] @ X @ Cs[0]
        e_r, e_t = _norms(mo.pose_residuals(X, Y, G, C))
        return e_r, e_t, _sample_ok(m2, min_angle, min_axis_angle)

    e_r, e_t, valid = jax.vmap(hypothesis)(idx)
    return consensus(e_r, e_t, valid, threshold)


def from_motions(m, key, iterations, min_angle, min_axis_angle, threshold):
    """Inlier mask over the motions ``m`` (:class:`_motions.Motions`) of ``A_k X = X B_k``."""
    n = m.qA.shape[0]
    keys = jax.random.split(key, iterations)
    idx = jax.vmap(lambda k: jax.random.choice(k, n, (2,), replace=False))(keys)

    def hypothesis(ix):
        m2 = jax.tree_util.tree_map(lambda a: a[ix], m)
        X = cf.park_unaligned(m2, jnp.ones(2, m.qA.dtype))
        e_r, e_t = _norms(mo.motion_residuals(X, m))
        return e_r, e_t, _sample_ok(m2, min_angle, min_axis_angle)

    e_r, e_t, valid = jax.vmap(hypothesis)(idx)
    return consensus(e_r, e_t, valid, threshold)
