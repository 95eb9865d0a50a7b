"""Pose-set design: choose measurements that minimise the predicted calibration uncertainty.

D-optimality (maximise ``log det M``, ``M = sum_k J_k^T J_k`` of whitened per-measurement Jacobians;
docs/study.md, 'Pose-set design') is invariant to re-scaling the parameters, so rad and mm mix
safely.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import _linalg as la
from .._checks import check_finite, check_int, check_poses, check_positive, is_traced
from ..lie import _se3 as se3, _so3 as so3


class Selection(NamedTuple):
    """Result of :func:`select_poses`: chosen candidate ``indices`` (k,), ``log_det`` of the
    information of the chosen set, and ``exchanges`` made after the greedy pass."""

    indices: np.ndarray
    log_det: float
    exchanges: int


def _logdet(M):
    # M is symmetric positive semi-definite here; Cholesky in plain jnp (no batched LAPACK).
    val = la.logdet_spd(M)
    return jnp.where(jnp.isfinite(val), val, -jnp.inf)


@jax.jit
def _gains(M, blocks):
    # log det(M + J^T J) - log det M = log det(I + J M^-1 J^T) (matrix determinant lemma).
    Minv = la.spd_inverse(M)
    S = jnp.eye(blocks.shape[1]) + jnp.einsum("nip,pq,njq->nij", blocks, Minv, blocks)
    return jax.vmap(_logdet)(S)


def select_poses(
    candidate_jacobians, k: int, *, ridge: float = 1e-9, exchange_passes: int = 2, required=()
) -> Selection:
    """Greedy D-optimal selection of ``k`` of ``N`` candidate measurements, then Fedorov exchange.

    Args:
        candidate_jacobians: ``(N, m, p)`` whitened Jacobian block of each candidate measurement
        with
            respect to the ``p`` calibration parameters (e.g. :func:`hand_eye_pose_jacobians`).
        k: how many to choose (``p <= k * m`` for an identifiable set).
        ridge: ``ridge * I`` regularises the empty start (relative to the mean block information).
        exchange_passes: passes of single swaps (selected <-> unselected) that increase ``log det``.
        required: candidate indices that must be in the set (e.g. a home pose).
    """
    J = jnp.asarray(candidate_jacobians, dtype=float)
    if J.ndim != 3:
        raise ValueError(f"candidate_jacobians must be (N, m, p), got shape {J.shape}")
    n, m, p = J.shape
    k = check_int("select_poses: k", k)
    if not 1 <= k <= n:
        raise ValueError(f"k must be between 1 and the number of candidates {n}, got {k}")
    check_positive("select_poses: ridge", ridge)
    exchange_passes = check_int("select_poses: exchange_passes", exchange_passes, 0)
    if not bool(jnp.all(jnp.isfinite(J))):
        raise ValueError("candidate_jacobians contain NaN or infinity")
    req = np.asarray(required).reshape(-1)
    if req.size and not np.issubdtype(req.dtype, np.integer):
        raise TypeError(f"select_poses: required must be integer indices, got {list(required)!r}")
    if req.size and (req.min() < 0 or req.max() >= n):
        raise ValueError(
            f"select_poses: required indices must be in [0, {n - 1}], got {req.tolist()}"
        )
    if len(set(req.tolist())) != req.size:
        raise ValueError(f"select_poses: required has duplicate indices: {req.tolist()}")
    if req.size > k:
        raise ValueError(f"select_poses: {req.size} required indices but k = {k}")
    info = jnp.einsum("nip,niq->npq", J, J)
    scale = float(jnp.trace(info.mean(0))) / p
    if not scale > 0:
        raise ValueError(
            "select_poses: candidate_jacobians are all zero: no candidate adds information"
        )
    M = ridge * scale * jnp.eye(p)
    chosen = [int(i) for i in req]
    for i in chosen:
        M = M + info[i]
    mask = np.zeros(n, bool)
    mask[chosen] = True
    while len(chosen) < k:
        g = np.array(_gains(M, J))
        g[mask | np.isnan(g)] = -np.inf
        best = int(np.argmax(g))
        if not np.isfinite(g[best]):
            raise ValueError(
                f"select_poses: no remaining candidate adds finite information after "
                f"{len(chosen)} of k = {k} (gains not finite; check the Jacobians' scale)"
            )
        chosen.append(best)
        mask[best] = True
        M = M + info[best]
    # Fedorov exchange: swap a chosen measurement for an unchosen one while log det improves.
    base = ridge * scale * jnp.eye(p)
    exchanges = 0
    for _ in range(exchange_passes):
        improved = False
        for pos in range(req.size, k):
            out = chosen[pos]
            M_without = M - info[out]
            g = np.array(_gains(M_without, J))
            g[mask] = -np.inf
            cand = int(np.argmax(g))
            if np.isfinite(g[cand]) and g[cand] > float(_logdet(M) - _logdet(M_without)) + 1e-12:
                chosen[pos] = cand
                mask[out], mask[cand] = False, True
                M = M_without + info[cand]
                exchanges += 1
                improved = True
        if not improved:
            break
    total = base + info[np.asarray(chosen)].sum(0)
    return Selection(np.asarray(chosen), float(_logdet(total)), exchanges)


def refine_design(
    params0, jacobian_fn: Callable, lower, upper, *, maxiter: int = 50, ridge: float = 1e-9
):
    """Gradient-based refinement of continuous measurement parameters (e.g. joint angles ``(k, 6)``)
    inside box limits, maximising ``log det sum_i J(params_i)^T J(params_i)`` with
    ``jaxopt.LBFGSB``.

    Args:
        params0: ``(k, d)`` starting parameters (e.g. from :func:`select_poses`).
        jacobian_fn: ``(d,) -> (m, p)`` whitened Jacobian of one measurement at those parameters.
        lower, upper: ``(d,)`` or ``(k, d)`` bounds (``lower <= upper``); the start is clipped
            into them.

    Returns:
        ``(params (k, d), log_det_start, log_det_end)``.
    """
    fn = "refine_design"
    maxiter = check_int(f"{fn}: maxiter", maxiter, 1)
    check_positive(f"{fn}: ridge", ridge)
    check_finite(f"{fn}: params0", params0)
    params0 = jnp.asarray(params0, dtype=float)
    bounds = []
    for name, b in (("lower", lower), ("upper", upper)):
        try:
            bounds.append(jnp.broadcast_to(jnp.asarray(b, float), params0.shape))
        except ValueError:
            raise ValueError(
                f"{fn}: {name} of shape {np.shape(b)} does not broadcast to params0's "
                f"{params0.shape} (give (d,) or (k, d) bounds)"
            ) from None
    lower, upper = bounds
    if not is_traced(lower, upper):
        bad = ~(np.asarray(lower) <= np.asarray(upper))  # NaN bounds count as bad too
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(
                f"{fn}: need lower <= upper, got lower {float(lower[idx]):g} > upper "
                f"{float(upper[idx]):g} at {idx}"
            )
    params0 = jnp.clip(params0, lower, upper)  # the start inside the box (also the fallback)

    def neg_logdet(params):
        J = jax.vmap(jacobian_fn)(params)
        M = jnp.einsum("kip,kiq->pq", J, J)
        p = M.shape[0]
        return -_logdet(M + ridge * jnp.trace(M) / p * jnp.eye(p))

    import jaxopt  # imported here: it pulls in scipy.optimize, seconds of start-up for every user

    solver = jaxopt.LBFGSB(fun=neg_logdet, maxiter=maxiter)
    start = float(-neg_logdet(params0))
    res = solver.run(params0, bounds=(lower, upper))
    end = float(-neg_logdet(res.params))
    if not end >= start:  # never return a worse design than the start
        return params0, start, start
    return res.params, start, end


def _pose_residual(X, Y, G, C):
    # Camera-pose residual of G X C = Y: [Log(R_P^T R_C), t_C - t_P] with P = X^-1 G^-1 Y, the
    # prediction of C (noise model R <- R Exp(e), t <- t + e).
    P = se3.inverse(X) @ se3.inverse(G) @ Y
    return jnp.concatenate([so3.log_matrix(P[:3, :3].T @ C[:3, :3]), C[:3, 3] - P[:3, 3]])


def hand_eye_pose_jacobians(
    T_base_gripper,
    X,
    Y,
    rotation_sigma: float,
    translation_sigma: float,
    setup: str = "eye_in_hand",
):
    """``(N, 6, 12)`` whitened Jacobians of the maximum-likelihood hand-eye residual (one camera
    pose per robot pose; unknowns X then Y, right perturbations) at nominal ``X = T_gripper_cam``
    and ``Y = T_base_target`` (eye-to-hand: ``T_base_cam`` and ``T_gripper_target``), for
    :func:`select_poses`. Noise: ``rotation_sigma`` rad and ``translation_sigma`` length units."""
    if setup not in ("eye_in_hand", "eye_to_hand"):
        raise ValueError(f"setup must be 'eye_in_hand' or 'eye_to_hand', got {setup!r}")
    fn = "hand_eye_pose_jacobians"
    check_poses(f"{fn}: T_base_gripper", T_base_gripper)
    for name, T in (("X", X), ("Y", Y)):
        if np.shape(T) != (4, 4):
            raise ValueError(f"{fn}: {name} must be one (4, 4) pose, got shape {np.shape(T)}")
        check_poses(f"{fn}: {name}", T)
    check_positive(f"{fn}: rotation_sigma", rotation_sigma)
    check_positive(f"{fn}: translation_sigma", translation_sigma)
    G = jnp.asarray(T_base_gripper, float)
    G = G if setup == "eye_in_hand" else se3.inverse(G)
    X, Y = jnp.asarray(X, float), jnp.asarray(Y, float)

    def one(Gi):
        Ci = se3.inverse(X) @ se3.inverse(Gi) @ Y  # noise-free measurement at the nominal unknowns
        f = lambda d: _pose_residual(se3.retract(X, d[:6]), se3.retract(Y, d[6:]), Gi, Ci)  # noqa: E731
        return jax.jacfwd(f)(jnp.zeros(12))

    J = jax.vmap(one)(G.reshape(-1, 4, 4)).reshape(*G.shape[:-2], 6, 12)
    w = jnp.concatenate([jnp.full(3, 1.0 / rotation_sigma), jnp.full(3, 1.0 / translation_sigma)])
    return J * w[:, None]
