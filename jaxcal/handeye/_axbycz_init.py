"""Initial estimates for ``A_i X B_i = Y C_i Z`` that need no user guess (docs/handeye.md, 'AXB =
YCZ').

- ``groups``: data where robot 1 is held still (``A`` fixed) or robot 2 is (``C`` fixed) reduce to
  two AX=YB problems: with ``C_j = C_0``, ``A_j X = V B_j^-1`` (``V = Y C_0 Z``) gives ``X``; with
  ``A_j = A_0``, ``C_j Z = W B_j`` (``W = Y^-1 A_0 X``) gives ``Z``; then ``Y = A_0 X W^-1`` or
  ``Y = V Z^-1 C_0^-1``, whichever fits the data better (Yan et al.'s DK / Ma et al.'s Prob1 logic,
  here with Shah's closed form). Needs at least 3 measurements in each held-still group.
- ``kronecker``: general data, sign-free. With ``K = R_Z^T ⊗ R_Y`` each measurement gives 9 linear
  equations ``(R_B^T ⊗ R_A) vec_c(R_X) - (vec_c(R_C)^T ⊗ I_9) vec_c(K) = 0`` in 90 unknowns; the
  null vector gives ``R_X`` and, after the Van Loan-Pitsianis rearrangement of ``K`` (rank one),
  ``R_Y`` and ``R_Z``. Needs at least 10 measurements.

Translations then follow linearly from ``R_A t_X - t_Y - R_Y R_C t_Z = R_Y t_C - t_A - R_A R_X
t_B``. All functions handle one problem and are jit/vmap safe; held-still groups are found with
masks.
"""

from __future__ import annotations

import jax.numpy as jnp

from .. import _linalg as la
from ..lie import _se3 as se3
from . import _axyb_closed as closed, _axyb_refine as rf

MIN_GROUP = 3
MIN_KRONECKER = 10


def translations(A, B, C, R_X, R_Y, R_Z):
    """Least-squares ``(t_X, t_Y, t_Z)`` for fixed rotations."""
    R_A, t_A = se3.to_rt(A)
    _, t_B = se3.to_rt(B)
    R_C, t_C = se3.to_rt(C)
    n = A.shape[0]
    eye = jnp.broadcast_to(jnp.eye(3, dtype=A.dtype), (n, 3, 3))
    M = jnp.concatenate([R_A, -eye, -(R_Y @ R_C)], -1).reshape(3 * n, 9)
    rhs = (t_C @ R_Y.T - t_A - jnp.einsum("nij,nj->ni", R_A, t_B @ R_X.T)).reshape(3 * n)
    t = la.lstsq(M, rhs)
    return t[:3], t[3:6], t[6:9]


def kronecker(A, B, C):
    """Sign-free linear rotation estimate from general data, then linear translations."""
    R_A, R_B, R_C = A[:, :3, :3], B[:, :3, :3], C[:, :3, :3]
    n = A.shape[0]
    dt = A.dtype
    # (R_B^T ⊗ R_A)[3a + c, 3b + d] = R_B[b, a] R_A[c, d]
    left = jnp.einsum("nba,ncd->nacbd", R_B, R_A).reshape(n, 9, 9)
    vec_c = jnp.swapaxes(R_C, -1, -2).reshape(n, 9)
    right = jnp.einsum("nk,ij->nikj", vec_c, jnp.eye(9, dtype=dt)).reshape(n, 9, 81)
    M = jnp.concatenate([left, -right], -1)
    v = la.null_vector(M.reshape(9 * n, 90))
    R_X = closed.normalize_rotation(closed.reshape_c(v[:9]))
    K = v[9:].reshape(9, 9).T  # vec_c -> matrix
    # Van Loan-Pitsianis: row i + 3 j of Rr is vec_c of the 3x3 block (i, j) of K = R_Z^T ⊗ R_Y.
    blocks = K.reshape(3, 3, 3, 3)  # [i, r, j, c] = K[3 i + r, 3 j + c]
    Rr = jnp.transpose(blocks, (2, 0, 3, 1)).reshape(9, 9)  # [3 j + i, 3 c + r]
    u, _, w = la.svd_top(Rr)
    R_Zt = closed.normalize_rotation(closed.reshape_c(u))
    R_Y = closed.normalize_rotation(closed.reshape_c(w))
    R_Z = R_Zt.T
    t_X, t_Y, t_Z = translations(A, B, C, R_X, R_Y, R_Z)
    return se3.from_rt(R_X, t_X), se3.from_rt(R_Y, t_Y), se3.from_rt(R_Z, t_Z)


def held_still(T, tol):
    """Mask of the largest group of measurements sharing one pose, the index of that pose, and the
    group's size."""
    same = rf.same_pose(T, tol)
    counts = jnp.sum(same, -1)
    ref = jnp.argmax(counts)
    return same[ref], ref, counts[ref]


def groups(A, B, C, tol):
    """Two-step estimate from the held-still groups; also returns whether both groups are usable."""
    mask_c, ref_c, n_c = held_still(C, tol)
    mask_a, ref_a, n_a = held_still(A, tol)
    wc = mask_c.astype(A.dtype)
    wa = mask_a.astype(A.dtype)
    X, V = closed.shah(A, se3.inverse(B), wc)  # A_j X = V B_j^-1 with C fixed
    Z, W = closed.shah(C, B, wa)  # C_j Z = W B_j with A fixed
    A0, C0 = A[ref_a], C[ref_c]
    Y1 = A0 @ X @ se3.inverse(W)
    Y2 = V @ se3.inverse(Z) @ se3.inverse(C0)
    c1 = cost(A, B, C, (X, Y1, Z))
    c2 = cost(A, B, C, (X, Y2, Z))
    Y = jnp.where(c1 <= c2, Y1, Y2)
    usable = (n_a >= MIN_GROUP) & (n_c >= MIN_GROUP)
    return (X, Y, Z), usable


def predicted_B(A, C, x):
    X, Y, Z = x
    return se3.inverse(X) @ se3.inverse(A) @ Y @ C @ Z


def cost(A, B, C, x):
    """Scale-free misfit used to choose between starts: RMS angle (rad) + RMS distance / scale."""
    r = rf.pose_residual(predicted_B(A, C, x), B)
    rot, trans = rf.rms_parts(r)
    scale = jnp.sqrt(jnp.mean(jnp.sum(B[:, :3, 3] ** 2, -1))) + 1e-300
    c = rot + trans / scale
    return jnp.where(jnp.isfinite(c), c, jnp.inf)
