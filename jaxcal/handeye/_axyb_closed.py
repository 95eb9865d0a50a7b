"""Closed forms for robot-world / hand-eye ``A_i X = Y B_i`` (one problem; jit/vmap safe).

Both take optional per-measurement weights (``0`` drops a measurement), which the AXB=YCZ
initialisation uses to solve the sub-problems hidden in data where one robot is held still.

- Shah (2013), as in OpenCV ``CALIB_ROBOT_WORLD_HAND_EYE_SHAH``: ``vec_c(R_Y) = (R_B ⊗ R_A)
vec_c(R_X)``,
  so the top singular pair of ``K = sum_i R_B,i ⊗ R_A,i`` gives both rotations (docs/handeye.md, 'AX
  = YB'); translations by linear least squares on ``-R_A t_X + t_Y = t_A - R_Y t_B``.
- Li, Wang, Wu (2010), Kronecker form as in OpenCV ``..._LI``: one 12N x 24 linear least squares
over
  ``[vec_r(R_X), vec_r(R_Y), t_X, t_Y]``; its rotation scale is set by the translation rows, so
  it depends on the length unit and fails when every translation is zero.
"""

from __future__ import annotations

import jax.numpy as jnp

from .. import _linalg as la
from ..lie import _se3 as se3, _so3 as so3


def normalize_rotation(M):
    """Nearest rotation to ``sign(det M) M`` (OpenCV's ``normalizeRotation``: the cube-root rescale
    there changes only the sign)."""
    s = jnp.sign(la.det3(M))
    return so3.project(jnp.where(s == 0, 1.0, s) * M)


def reshape_c(v):
    """Column-major 3x3 from a 9-vector: ``M[j, i] = v[3 i + j]``."""
    return v.reshape(3, 3).T


def _weights(w, n, dtype):
    return jnp.ones(n, dtype) if w is None else jnp.asarray(w, dtype)


def translations(A, B, R_X, R_Y, w=None):
    """Least-squares ``(t_X, t_Y)`` from ``-R_A t_X + t_Y = t_A - R_Y t_B`` for fixed rotations."""
    R_A, t_A = se3.to_rt(A)
    _, t_B = se3.to_rt(B)
    n = A.shape[0]
    sw = jnp.sqrt(_weights(w, n, A.dtype))[:, None, None]
    eye = jnp.broadcast_to(jnp.eye(3, dtype=A.dtype), (n, 3, 3))
    M = (jnp.concatenate([-R_A, eye], -1) * sw).reshape(3 * n, 6)
    rhs = ((t_A - t_B @ R_Y.T)[..., None] * sw).reshape(3 * n)
    t = la.lstsq(M, rhs)
    return t[:3], t[3:]


def shah(A, B, w=None):
    """Shah's Kronecker/SVD closed form: ``(X, Y)`` with ``A_i X = Y B_i``."""
    R_A, _ = se3.to_rt(A)
    R_B, _ = se3.to_rt(B)
    w = _weights(w, A.shape[0], A.dtype)
    # kron(R_B, R_A)[3a + c, 3b + d] = R_B[a, b] R_A[c, d], summed over measurements.
    K = jnp.einsum("n,nab,ncd->acbd", w, R_B, R_A).reshape(9, 9)
    u, _, v = la.svd_top(K)
    R_X = normalize_rotation(reshape_c(v))
    R_Y = normalize_rotation(reshape_c(u))
    t_X, t_Y = translations(A, B, R_X, R_Y, w)
    return se3.from_rt(R_X, t_X), se3.from_rt(R_Y, t_Y)


def li(A, B, w=None):
    """Li et al.'s joint Kronecker linear least squares: ``(X, Y)`` with ``A_i X = Y B_i``.

    Unknowns ``[vec_r(R_X), vec_r(R_Y), t_X, t_Y]`` (24). Per measurement the rows are
    ``[R_A ⊗ I, -(I ⊗ R_B^T), 0, 0] x = 0`` (rotation, ``vec_r(R_A R_X) = vec_r(R_Y R_B)``) and
    ``[0, I ⊗ t_B^T, -R_A, I] x = t_A`` (translation, ``R_A t_X + t_A = R_Y t_B + t_Y``). Their
    normal equations are assembled from the Kronecker identities (``(P ⊗ Q)^T (R ⊗ S) = P^T R ⊗
    Q^T S``, rotations orthonormal) as sums over the measurements, never as the ``12 N x 24``
    matrix (its product was 2/3 of the cost batched)."""
    R_A, t_A = se3.to_rt(A)
    R_B, t_B = se3.to_rt(B)
    dt = A.dtype
    w = _weights(w, A.shape[0], dt)
    W = jnp.sum(w)
    I3, I9 = jnp.eye(3, dtype=dt), jnp.eye(9, dtype=dt)
    # (R_A ⊗ I)^T (I ⊗ R_B^T) = R_A^T ⊗ R_B^T: [3a + c, 3b + d] = R_A[b, a] R_B[d, c].
    S = jnp.einsum("n,nba,ndc->acbd", w, R_A, R_B).reshape(9, 9)
    tBtB = jnp.einsum("n,nc,nd->cd", w, t_B, t_B)
    # (I ⊗ t_B^T)^T R_A = (I ⊗ t_B) R_A: [3a + c, e] = t_B[c] R_A[a, e].
    YtX = jnp.einsum("n,nc,nae->ace", w, t_B, R_A).reshape(9, 3)
    YtY = jnp.kron(I3, jnp.einsum("n,nc->c", w, t_B)[:, None])
    RAt = jnp.einsum("n,nba->ab", w, R_A)  # sum of w R_A^T
    Z93 = jnp.zeros((9, 3), dt)
    N = jnp.block(
        [
            [W * I9, -S, Z93, Z93],
            [-S.T, W * I9 + jnp.kron(I3, tBtB), -YtX, YtY],
            [Z93.T, -YtX.T, W * I3, -RAt],
            [Z93.T, YtY.T, -RAt.T, W * I3],
        ]
    )
    g = jnp.concatenate(
        [
            jnp.zeros(9, dt),
            jnp.einsum("n,na,nc->ac", w, t_A, t_B).reshape(9),  # (I ⊗ t_B) t_A
            -jnp.einsum("n,nba,nb->a", w, R_A, t_A),  # -R_A^T t_A
            jnp.einsum("n,na->a", w, t_A),
        ]
    )
    x = la.normal_cholesky_solve(N, g)  # 24 unknowns: Cholesky, not a 24x24 Jacobi eigen-solve
    R_X = normalize_rotation(x[:9].reshape(3, 3))
    R_Y = normalize_rotation(x[9:18].reshape(3, 3))
    return se3.from_rt(R_X, x[18:21]), se3.from_rt(R_Y, x[21:24])
