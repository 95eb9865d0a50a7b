"""Noise variances of residual blocks whose covariance is linear in them (the driver's
``noise_components``): ``S_i = diag(s_g over the columns of group g) + sum_k t_k D_ik``.

The groups are the sensor's own per-column variances (as ``noise_groups``); the components
``D_ik`` ``(d, d)`` carry noise from elsewhere into each block by a known map, e.g. a robot pose's
rotation noise through the lever arm of that pose (``J_i J_i^T``), which no constant covariance of
the block can absorb. Estimated by maximum likelihood of the Gaussian residual blocks: started by
the method of moments on the diagonals, then a fixed number of Fisher-scoring steps (the score and
expected information of ``-1/2 sum_i (log det S_i + r_i^T S_i^-1 r_i)``; every entry of ``r_i
r_i^T`` counts, so the correlation a component leaves between columns tells it from the groups).
Closed-form steps, differentiable, plain jnp (no batched LAPACK: :mod:`jaxcal._linalg`).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import _linalg as la

# The moment start keeps each group's variance above this fraction of its columns' mean square, and
# a scoring step cuts a group's variance to no less than this fraction of its value before: a
# variance at (or stepped to) 0 would make a block's covariance singular when the components do not
# span every column.
STEP_FLOOR = 0.1
# Fisher-scoring steps after the moment start (each a closed-form solve; unrolled).
SCORING_STEPS = 3


def estimate(
    r: Float[Array, "n d"],
    mask: Float[Array, " n"],
    groups: tuple[int, ...],
    D: Float[Array, "n k d d"],
    relative_floor=0.0,
    steps: int = SCORING_STEPS,
) -> tuple[Float[Array, " g"], Float[Array, " k"]]:
    """``(s, t)``: the groups' variances ``s`` ``(G,)`` and the components' ``t`` ``(K,)`` of the
    residual blocks ``r`` (rows in ``mask``), ``groups`` a group index per column, ``D`` the
    components per block (symmetric positive semi-definite, in the units of ``r``). Each group's
    variance is kept above ``relative_floor`` times its columns' mean square, the components' above
    0."""
    n_cols = r.shape[1]
    E = np.zeros((n_cols, max(groups) + 1))
    E[np.arange(n_cols), np.asarray(groups)] = 1.0  # column -> group indicator
    width = E.sum(0)
    E = jnp.asarray(E, r.dtype)
    n_g, n_k = E.shape[1], D.shape[1]
    m = mask.astype(r.dtype)
    n = jnp.maximum(jnp.sum(m), 1.0)
    sq = r * r
    v_col = jnp.maximum(jnp.sum(m[:, None] * sq, 0) / n, 1e-300)  # (d,) each column's scale
    v_grp = (v_col @ E) / width
    # A component's lone value: the least-squares fit of r_i r_i^T by t_k D_ik alone.
    rDr = jnp.einsum("nkij,ni,nj->nk", D, r, r)
    DD = jnp.sum(D * D, (-2, -1))
    alone = jnp.maximum(
        jnp.sum(m[:, None] * rDr, 0) / jnp.maximum(jnp.sum(m[:, None] * DD, 0), 1e-300), 1e-300
    )
    scale = jnp.concatenate([v_grp, alone])  # the unknowns' typical sizes
    eye = jnp.eye(n_g + n_k, dtype=r.dtype)

    # Method of moments on the diagonals, each column's equations in units of its mean square:
    # E r_ij^2 = s_g(j) + sum_k t_k (D_ik)_jj.
    a_grp = jnp.broadcast_to((E * v_grp[None, :] / v_col[:, None])[None], (r.shape[0], n_cols, n_g))
    a_cmp = jnp.diagonal(D, axis1=-2, axis2=-1).swapaxes(-1, -2) * alone / v_col[:, None]
    a = jnp.concatenate([a_grp, a_cmp], -1) * m[:, None, None]  # (n, d, G + K)
    y = sq / v_col
    N = jnp.einsum("nja,njb->ab", a, a)
    phi = la.spd_solve(N + 1e-9 * jnp.trace(N) * eye, jnp.einsum("nja,nj->a", a, y))
    s = jnp.maximum(phi[:n_g], jnp.maximum(relative_floor, STEP_FLOOR)) * v_grp
    t = jnp.maximum(phi[n_g:], 0.0) * alone

    eye_d = jnp.eye(n_cols, dtype=r.dtype)
    for _ in range(steps):
        S = (s @ E.T)[None, :, None] * eye_d + jnp.einsum("k,nkij->nij", t, D)
        P = la.spd_inverse(S)
        u = jnp.sum(P * r[:, None, :], -1)
        PD = la.mm(P[:, None], D)  # (n, K, d, d)
        # score = 1/2 sum_i (u^T D u - tr(P D)); Fisher F_ab = 1/2 sum_i tr(P D_a P D_b), with
        # D = e_j e_j^T for a column: (P D_k P)_jj = sum_l (P D_k)_jl P_jl (P symmetric).
        s_col = 0.5 * jnp.sum(m[:, None] * (u * u - jnp.diagonal(P, axis1=-2, axis2=-1)), 0)
        s_cmp = 0.5 * jnp.einsum("n,nij,nkij->k", m, u[:, :, None] * u[:, None, :] - P, D)
        F_cc = 0.5 * jnp.sum(m[:, None, None] * P * P, 0)
        F_ck = 0.5 * jnp.einsum("n,nkjl,njl->jk", m, PD, P)
        F_kk = 0.5 * jnp.einsum("n,naij,nbji->ab", m, PD, PD)
        F = jnp.block([[E.T @ F_cc @ E, E.T @ F_ck], [F_ck.T @ E, F_kk]])
        score = jnp.concatenate([s_col @ E, s_cmp])
        Fz = scale[:, None] * F * scale[None, :]
        step = scale * la.spd_solve(Fz + 1e-9 * jnp.trace(Fz) * eye, scale * score)
        s = jnp.maximum(s + step[:n_g], jnp.maximum(relative_floor * v_grp, STEP_FLOOR * s))
        # A variance clamped to 0 stays exactly 0: a tiny floor would make products with it
        # subnormal, and subnormal arithmetic is slow on x86.
        t = jnp.maximum(t + step[n_g:], 0.0)
    return s, t


def covariances(
    s: Float[Array, " g"],
    t: Float[Array, " k"],
    groups: tuple[int, ...],
    D: Float[Array, "n k d d"],
) -> Float[Array, "n d d"]:
    """The blocks' covariances ``S_i`` for the variances ``(s, t)`` of :func:`estimate`."""
    col = s[jnp.asarray(groups)]
    return col[None, :, None] * jnp.eye(len(groups), dtype=s.dtype) + jnp.einsum(
        "k,nkij->nij", t, D
    )
