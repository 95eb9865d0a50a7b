"""Maximum-likelihood hand-eye refinement in the absolute-pose form.

Unknowns ``X`` and the fixed ``Y`` (``T_base_target`` eye-in-hand, ``T_gripper_target`` eye-to-hand)
with ``G_i X C_i = Y``; one 6-residual per pose compares the measured ``C_i = T_cam_target`` with
the predicted ``inv(X) inv(G_i) Y`` (:func:`_motions.pose_residuals`), whitened by the sensor noise
(given, or estimated per rotation/translation group by the driver). It runs on the one driver,
``jaxcal.least_squares`` (optimistix), with the closed-form Jacobian of :func:`jacobian` steering
the steps; ``X``'s covariance is the 6x6 block of the joint ``(X, Y)`` covariance.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import _linalg as la
from ..solve import Pose, _status, least_squares
from . import _axxb_closed as cf, _axxb_stats as stats, _motions as mo

NUM_PARAMS = 12
# Rotation and translation residual components: one noise group each.
NOISE_GROUPS = (0, 0, 0, 1, 1, 1)


def _jl_inv_coefficient(theta_sq):
    """``d = (1 - (t/2) cot(t/2)) / t^2`` of ``Jl^-1 = I - [r]x/2 + d [r]x^2`` (series near 0)."""
    small = theta_sq < 1e-6
    t2 = jnp.where(small, 1.0, theta_sq)
    half = 0.5 * jnp.sqrt(t2)
    exact = (1.0 - half * jnp.cos(half) / jnp.sin(half)) / t2
    return jnp.where(small, 1.0 / 12.0 + theta_sq / 720.0 + theta_sq**2 / 30240.0, exact)


# Structure of arrays: a 3x3 matrix is a tuple of 3 rows of 3 arrays (one entry over all poses),
# a 3-vector a tuple of 3 arrays. Under vmap every operation is then elementwise over contiguous
# (batch, N) arrays; 3x3 stacks with a minor dimension of 3 vectorise poorly on CPU, and building
# the (N, 6, 12) Jacobian by concatenation costs more than the arithmetic.
def _t(A):
    return tuple(tuple(A[j][i] for j in range(3)) for i in range(3))


def _mm(A, B):
    return tuple(
        tuple(sum(A[i][k] * B[k][j] for k in range(3)) for j in range(3)) for i in range(3)
    )


def _mv(A, v):
    return tuple(sum(A[i][k] * v[k] for k in range(3)) for i in range(3))


def _hat(v):
    z = jnp.zeros_like(v[0])
    return ((z, -v[2], v[1]), (v[2], z, -v[0]), (-v[1], v[0], z))


def _matrix(M):
    return tuple(tuple(M[..., i, j] for j in range(3)) for i in range(3))


def _log(R):
    """Rotation vector of a rotation in structure-of-arrays form: Shepperd's quaternion (largest
    pivot, picked by selects rather than a gather), then ``2 atan2(|v|, w) v / |v|``."""
    p = (
        1.0 + R[0][0] + R[1][1] + R[2][2],
        1.0 + R[0][0] - R[1][1] - R[2][2],
        1.0 - R[0][0] + R[1][1] - R[2][2],
        1.0 - R[0][0] - R[1][1] + R[2][2],
    )
    a, b, c = R[2][1] - R[1][2], R[0][2] - R[2][0], R[1][0] - R[0][1]
    d, e, f = R[0][1] + R[1][0], R[0][2] + R[2][0], R[1][2] + R[2][1]
    cand = ((p[0], a, b, c), (a, p[1], d, e), (b, d, p[2], f), (c, e, f, p[3]))
    pick1, pick3 = p[1] > p[0], p[3] > p[2]
    upper = jnp.where(pick3, p[3], p[2]) > jnp.where(pick1, p[1], p[0])
    q = [
        jnp.where(
            upper,
            jnp.where(pick3, cand[3][k], cand[2][k]),
            jnp.where(pick1, cand[1][k], cand[0][k]),
        )
        for k in range(4)
    ]
    sign = jnp.where(q[0] < 0, -1.0, 1.0) / jnp.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    w, x, y, z = (sign * qk for qk in q)
    n2 = x * x + y * y + z * z
    small = n2 < 1e-12
    n = jnp.sqrt(jnp.where(small, 1.0, n2))
    ws = jnp.where(small, w, 1.0)
    xs = n2 / (ws * ws)
    k = jnp.where(small, (2.0 / ws) * (1.0 - xs / 3.0 + xs**2 / 5.0), 2.0 * jnp.arctan2(n, w) / n)
    return (k * x, k * y, k * z)


def pack(G, C):
    """``(24, N)`` rows of the data the normal equations read: ``R_G`` (9, row-major), ``t_G``,
    ``R_C``, ``t_C``."""
    n = G.shape[0]
    return jnp.concatenate(
        [G[:, :3, :3].reshape(n, 9).T, G[:, :3, 3].T, C[:, :3, :3].reshape(n, 9).T, C[:, :3, 3].T],
        0,
    )


def normal_equations(X, Y, D, w):
    """``(r, H, g)``: pose residuals ``(N, 6)`` and the weighted normal equations ``H = J^T W^2 J``
    ``(12, 12)``, ``g = J^T W^2 r`` for the right perturbations ``X Exp(dx)``, ``Y Exp(dy)``.

    ``D`` is :func:`pack` ``(G, C)``, ``w`` ``(N, 6)`` the residual weights. With
    ``P = inv(X) inv(G) Y`` the prediction and ``r = [Log(R_P^T R_C), t_C - t_P]``, each pose's
    Jacobian is ``[[Jl^-1 R_P^T, 0, -Jl^-1, 0], [-[t_P]x, I, 0, -R_P]]`` (``Jl^-1`` the inverse
    left Jacobian of SO(3) at the rotation residual); the 16 3x3 blocks of ``H`` are summed over
    the poses from those blocks directly.
    """
    RG = tuple(tuple(D[3 * i + j] for j in range(3)) for i in range(3))
    tG = (D[9], D[10], D[11])
    RC = tuple(tuple(D[12 + 3 * i + j] for j in range(3)) for i in range(3))
    tC = (D[21], D[22], D[23])
    RX, tX, RY, tY = _matrix(X[:3, :3]), X[:3, 3], _matrix(Y[:3, :3]), Y[:3, 3]
    RGt = _t(RG)
    RP = _mm(_t(RX), _mm(RGt, RY))
    u = _mv(RGt, tuple(tY[i] - tG[i] for i in range(3)))
    tP = _mv(_t(RX), tuple(u[i] - tX[i] for i in range(3)))
    RPt = _t(RP)
    rR = _log(_mm(RPt, RC))
    rt = tuple(tC[i] - tP[i] for i in range(3))
    K = _hat(rR)
    KK = _mm(K, K)
    dk = _jl_inv_coefficient(rR[0] ** 2 + rR[1] ** 2 + rR[2] ** 2)
    Jli = tuple(
        tuple((1.0 if i == j else 0.0) - 0.5 * K[i][j] + dk * KK[i][j] for j in range(3))
        for i in range(3)
    )
    wr = tuple(w[:, i] for i in range(3))
    wt = tuple(w[:, 3 + i] for i in range(3))
    A = _mm(Jli, RPt)
    Bt = _hat(tP)
    # Weighted blocks of each pose's Jacobian rows: a = Wr Jl^-1 R_P^T, ly = Wr Jl^-1 (dy rotation,
    # sign folded below), b = -Wt [t_P]x, q = Wt R_P (dy translation, sign folded below).
    a = tuple(tuple(wr[i] * A[i][j] for j in range(3)) for i in range(3))
    ly = tuple(tuple(wr[i] * Jli[i][j] for j in range(3)) for i in range(3))
    b = tuple(tuple(-wt[i] * Bt[i][j] for j in range(3)) for i in range(3))
    q = tuple(tuple(wt[i] * RP[i][j] for j in range(3)) for i in range(3))
    er = tuple(wr[i] * rR[i] for i in range(3))
    et = tuple(wt[i] * rt[i] for i in range(3))

    def gram(P, Q):  # sum over poses of P^T Q
        return jnp.stack(
            [
                jnp.stack([jnp.sum(sum(P[k][i] * Q[k][j] for k in range(3))) for j in range(3)])
                for i in range(3)
            ]
        )

    def tv(P, v):  # sum over poses of P^T v
        return jnp.stack([jnp.sum(sum(P[k][i] * v[k] for k in range(3))) for i in range(3)])

    H00 = gram(a, a) + gram(b, b)
    H01 = jnp.stack([jnp.stack([jnp.sum(b[j][i] * wt[j]) for j in range(3)]) for i in range(3)])
    H02 = -gram(a, ly)
    H03 = -gram(b, q)
    H11 = jnp.diag(jnp.stack([jnp.sum(wt[i] * wt[i]) for i in range(3)]))
    H13 = -jnp.stack([jnp.stack([jnp.sum(wt[i] * q[i][j]) for j in range(3)]) for i in range(3)])
    H22 = gram(ly, ly)
    H33 = gram(q, q)
    Z = jnp.zeros((3, 3), X.dtype)
    H = jnp.block(
        [[H00, H01, H02, H03], [H01.T, H11, Z, H13], [H02.T, Z, H22, Z], [H03.T, H13.T, Z, H33]]
    )
    g = jnp.concatenate(
        [
            tv(a, er) + tv(b, et),
            jnp.stack([jnp.sum(wt[i] * et[i]) for i in range(3)]),
            -tv(ly, er),
            -tv(q, et),
        ]
    )
    return jnp.stack(list(rR) + list(rt), -1), H, g


def residual_fn(x, args):
    """Residual function of the driver: ``x = {"X": Pose, "Y": Pose}``, ``args = (G, C, D)``
    (``D = pack(G, C)``, read only by the normal equations)."""
    G, C, _ = args
    return mo.pose_residuals(x["X"].T, x["Y"].T, G, C)


def normal_fn(x, args, w):
    """Closed-form ``(r, H, g)`` for the driver (see :func:`normal_equations`)."""
    return normal_equations(x["X"].T, x["Y"].T, args[2], w)


def noise_weights(noise, mask):
    """Squared weights ``(wr2, wt2)`` per pose from the sensor noise ``(sigma_rot,
    sigma_trans)``."""
    m = mask.astype(noise.dtype)
    return m / noise[0] ** 2, m / noise[1] ** 2


def residual_weights(rR, rt, mask, robust: bool, length_scale):
    """Squared weights from the residuals' noise scale (:func:`_motions.noise_scale`)."""
    s_r, s_t = mo.noise_scale(jnp.concatenate([rR, rt], -1), mask, robust, NUM_PARAMS, length_scale)
    m = mask.astype(rR.dtype)
    return m / s_r**2, m / s_t**2


def block_weights(wr2, wt2):
    """``(N, 6)`` residual multipliers from the squared weights."""
    return jnp.concatenate(
        [
            jnp.broadcast_to(jnp.sqrt(wr2)[:, None], (wr2.shape[0], 3)),
            jnp.broadcast_to(jnp.sqrt(wt2)[:, None], (wt2.shape[0], 3)),
        ],
        -1,
    )


def linear_start(G, C, mask):
    """``(X0, Y0)`` by linear algebra alone, in O(N): Andreff's rotation (docs/handeye.md,
    'Andreff') over all pairs ``i < j`` of the poses in ``mask``, then both translations by the
    linear least squares of ``R_Gi t_X - t_Y = -R_Gi R_X t_Ci - t_Gi`` and ``R_Y`` the projection of
    ``sum R_Gi R_X R_Ci``.

    The all-pairs Kronecker sum factorises: with ``A_ij = inv(G_i) G_j``, ``B_ij = C_i inv(C_j)``,
    ``R_A (x) R_B = K_i K_j^T`` with ``K_i = R_Gi^T (x) R_Ci``; the pairs ``j < i`` contribute the
    transpose and ``i = j`` the identity, so ``S + S^T = K K^T - sum(m^2) I`` with ``K = sum m_i
    K_i`` and Andreff's null vector (the top eigenvector of ``S + S^T``) is the top eigenvector of
    ``K K^T`` (by repeated squaring): no per-pair work at all. Sign-free (no quaternion or logarithm
    branch), exact without noise.
    """
    m = mask.astype(G.dtype)
    RG, tG = G[:, :3, :3], G[:, :3, 3]
    RC, tC = C[:, :3, :3], C[:, :3, 3]
    # kron(R_G^T, R_C)[(a, b), (c, d)] = R_G[c, a] R_C[b, d], summed over the poses.
    K = jnp.einsum("n,nca,nbd->abcd", m, RG, RC).reshape(9, 9)
    RX = cf.andreff_rotation_from_vector(la.top_eigenvector(K @ K.T))
    # Translations: rows [R_Gi, -I] [t_X; t_Y] = e_i; normal equations
    # [[s I, -Rs^T], [-Rs, s I]] [t_X; t_Y] = [b1; b2], eliminate t_Y = (b2 + Rs t_X) / s.
    e = -mo.mv(RG, mo.mv(RX[None], tC)) - tG
    sm = jnp.maximum(jnp.sum(m), 1.0)
    eye = jnp.eye(3, dtype=G.dtype)
    Rs = jnp.sum(m[:, None, None] * RG, 0)
    b1 = jnp.sum(m[:, None] * mo.mv(jnp.swapaxes(RG, -1, -2), e), 0)
    b2 = -jnp.sum(m[:, None] * e, 0)
    # The Schur complement is positive definite unless every rotation is the same (then tX is
    # undetermined and the ridge keeps it finite; such data are refused by the screening anyway).
    S = sm * eye - Rs.T @ Rs / sm
    tX = la.spd_solve(S + 1e-12 * jnp.trace(S) * eye + 1e-300 * eye, b1 + Rs.T @ b2 / sm)
    tY = (b2 + Rs @ tX) / sm
    RY = la.nearest_rotation(jnp.sum(m[:, None, None] * mo.mm(RG, mo.mm(RX[None], RC)), 0))
    return cf._pose(RX, tX), cf._pose(RY, tY)


class Refined(NamedTuple):
    X: jax.Array
    Y: jax.Array
    num_steps: jax.Array
    converged: jax.Array
    robust_weights: jax.Array
    stats: tuple  # (cov, std, rank, condition, s2, rms_rot, rms_trans), see statistics()


def refine(
    G,
    C,
    X0,
    Y0,
    mask,
    noise,
    *,
    noise_known: bool,
    robust=None,
    robust_threshold=None,
    robust_scale: bool = False,
    method: str = "lm",
) -> Refined:
    """Refine ``(X0, Y0)`` on the poses in ``mask`` with the driver.

    Args:
        noise: ``(sigma_rot, sigma_trans)`` of the sensor when ``noise_known``; else the driver
            estimates one standard deviation for the rotation and one for the translation
            components at a first optimum (weighted by the data's length scale) and solves again
            whitened by them (``robust_scale``: from medians, for data with outliers).
        robust, robust_threshold: robust loss per pose (IRLS in the driver).
    """
    scale = mo.length_scale(C[:, :3, 3])
    m = mask.astype(G.dtype)
    if noise_known:
        w = block_weights(*noise_weights(noise, mask))
        kw = dict(noise="known")
    else:
        w = block_weights(m, m / scale**2)
        kw = dict(
            noise="estimate",
            noise_groups=NOISE_GROUPS,
            noise_floor=jnp.full(2, 1e-9, G.dtype),  # in weighted units: 1e-9 rad, 1e-9 * scale
            noise_scale="median" if robust_scale else "rms",
        )
    sol = least_squares(
        residual_fn,
        {"X": Pose(X0), "Y": Pose(Y0)},
        (G, C, pack(G, C)),
        method=method,
        normal_equations=normal_fn,
        recentre=0,
        noise_at="start",
        weights=w,
        robust=robust,
        robust_threshold=robust_threshold,
        **kw,
    )
    X, Y = sol.x["X"], sol.x["Y"]
    # The unweighted residuals, recovered from the driver's weighted ones (no second evaluation).
    live = sol.weights > 0
    res = jnp.where(live, sol.residuals / jnp.where(live, sol.weights, 1.0), 0.0)
    rms_r, rms_t = stats.rms_rotation_translation(res, mask)
    # X's covariance: its block of the joint one (the marginal, Y integrated out).
    rank = jnp.maximum(sol.rank - 6, 0).astype(jnp.int32)
    cov = sol.covariance[:6, :6]
    st = (cov, sol.std[:6], rank, sol.condition, sol.noise_variance, rms_r, rms_t)
    return Refined(
        X,
        Y,
        sol.num_steps.astype(jnp.int32),
        sol.status_code != _status.MAX_STEPS,
        jax.lax.stop_gradient(sol.robust_weights),
        st,
    )


def statistics(X, Y, G, C, wr2, wt2, mask, noise_known: bool):
    """``(cov, std, rank, condition, s2, rms_rot, rms_trans)`` of ``X`` at a given ``(X, Y)`` (for
    closed forms): the 6x6 marginal of ``s^2 (J^T J)^-1`` with the squared weights ``wr2``, ``wt2``,
    ``s^2 = 1`` (known noise) or ``|r_w|^2 / (6 n - 12)``, and the residual RMS over ``mask``."""
    w = block_weights(wr2, wt2)
    r, H, _ = normal_equations(X, Y, pack(G, C), w)
    rw = (r * w).ravel()
    dof = jnp.maximum(6.0 * jnp.sum(mask) - NUM_PARAMS, 1.0)
    s2 = jnp.array(1.0, H.dtype) if noise_known else jnp.sum(rw * rw) / dof
    cov, std, rank, cond = stats.covariance(stats.marginal_information(H, 6), s2)
    rms_r, rms_t = stats.rms_rotation_translation(r, mask)
    return cov, std, rank, cond, s2, rms_r, rms_t
