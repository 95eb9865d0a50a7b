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
from ..solve._least_squares import unweighted_residuals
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


def normal_equations(X, Y, D, w, compact: bool = False):
    """``(r, H, g)``: pose residuals ``(N, 6)`` and the weighted normal equations ``H = J^T W^T W
    J`` ``(12, 12)``, ``g = J^T W^T W r`` for the right perturbations ``X Exp(dx)``, ``Y Exp(dy)``.

    ``D`` is :func:`pack` ``(G, C)``; ``w`` the residual weights, ``(N, 6)`` per component or
    ``(N, 6, 6)`` whitening matrices. With ``P = inv(X) inv(G) Y`` the prediction, the residual is
    the measurement's error in the camera frame, ``r = [Log(R_C R_P^T), t_C - t_P]`` (``= [R_C
    rho, t_C - t_P]`` with ``rho = Log(R_P^T R_C)``), and each pose's Jacobian is ``[[R_C Jl^-1
    R_P^T, 0, -R_C Jl^-1, 0], [-[t_P]x, I, 0, -R_P]]`` (``Jl^-1`` the inverse left Jacobian of
    SO(3) at ``rho``); the 16 3x3 blocks of ``H`` are summed over the poses from those blocks
    directly. ``compact``: fewer, larger operations that compile quicker and run slower batched
    (:func:`_normal_equations_compact`), for single problems.
    """
    if w.ndim == 3:
        return (_normal_equations_whitened_compact if compact else _normal_equations_whitened)(
            X, Y, D, w
        )
    return (_normal_equations_compact if compact else _normal_equations_diagonal)(X, Y, D, w)


def _pose_rows(X, Y, D):
    """Per-pose quantities of the residual in structure-of-arrays form: ``(R_P, t_P, rc, rt, Jc)``
    with ``rc = R_C rho`` the camera-frame rotation residual and ``Jc = R_C Jl^-1(rho)``."""
    RG = tuple(tuple(D[3 * i + j] for j in range(3)) for i in range(3))
    tG = (D[9], D[10], D[11])
    RC = tuple(tuple(D[12 + 3 * i + j] for j in range(3)) for i in range(3))
    tC = (D[21], D[22], D[23])
    RX, tX, RY, tY = _matrix(X[:3, :3]), X[:3, 3], _matrix(Y[:3, :3]), Y[:3, 3]
    RGt = _t(RG)
    RP = _mm(_t(RX), _mm(RGt, RY))
    u = _mv(RGt, tuple(tY[i] - tG[i] for i in range(3)))
    tP = _mv(_t(RX), tuple(u[i] - tX[i] for i in range(3)))
    rho = _log(_mm(_t(RP), RC))
    rt = tuple(tC[i] - tP[i] for i in range(3))
    K = _hat(rho)
    KK = _mm(K, K)
    dk = _jl_inv_coefficient(rho[0] ** 2 + rho[1] ** 2 + rho[2] ** 2)
    Jli = tuple(
        tuple((1.0 if i == j else 0.0) - 0.5 * K[i][j] + dk * KK[i][j] for j in range(3))
        for i in range(3)
    )
    return RP, tP, _mv(RC, rho), rt, _mm(RC, Jli)


# The compact forms (single problems): 3x3 matrices as (3, 3, N) stacks and 3-vectors as (3, N),
# the poses minor; each product is one broadcast multiply-reduce instead of 27 scalar products.
def _smm(A, B):
    return jnp.sum(A[:, :, None] * B[None, :, :], axis=1)


def _smv(A, v):
    return jnp.sum(A * v[None], axis=1)


def _shat(v):
    z = jnp.zeros_like(v[0])
    return jnp.stack(
        [jnp.stack([z, -v[2], v[1]]), jnp.stack([v[2], z, -v[0]]), jnp.stack([-v[1], v[0], z])]
    )


def _pose_rows_compact(X, Y, D):
    """:func:`_pose_rows` in stacked form: ``(R_P, t_P, rc, rt, Jc)`` as ``(3, 3, N)`` and
    ``(3, N)`` arrays."""
    n = D.shape[-1]
    RG, tG = D[:9].reshape(3, 3, n), D[9:12]
    RC, tC = D[12:21].reshape(3, 3, n), D[21:24]
    RXt = X[:3, :3].T[:, :, None]
    RGt = jnp.swapaxes(RG, 0, 1)
    RP = _smm(RXt, _smm(RGt, Y[:3, :3][:, :, None]))
    tP = _smv(RXt, _smv(RGt, Y[:3, 3][:, None] - tG) - X[:3, 3][:, None])
    rel = _smm(jnp.swapaxes(RP, 0, 1), RC)
    rho = jnp.stack(_log(tuple(tuple(rel[i, j] for j in range(3)) for i in range(3))))
    K = _shat(rho)
    dk = _jl_inv_coefficient(jnp.sum(rho * rho, 0))
    Jli = jnp.eye(3, dtype=rho.dtype)[:, :, None] - 0.5 * K + dk * _smm(K, K)
    return RP, tP, _smv(RC, rho), tC - tP, _smm(RC, Jli)


def _jacobian_compact(RP, tP, Jc):
    """``(6, 12, N)``: each pose's unweighted Jacobian ``[[R_C Jl^-1 R_P^T, 0, -R_C Jl^-1, 0],
    [-[t_P]x, I, 0, -R_P]]`` from the stacked :func:`_pose_rows_compact`."""
    Z = jnp.zeros_like(RP)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=RP.dtype)[:, :, None], RP.shape)
    rot = jnp.concatenate([_smm(Jc, jnp.swapaxes(RP, 0, 1)), Z, -Jc, Z], axis=1)
    trans = jnp.concatenate([-_shat(tP), eye, Z, -RP], axis=1)
    return jnp.concatenate([rot, trans], axis=0)


def _normal_equations_whitened_compact(X, Y, D, W):
    """:func:`_normal_equations_whitened` in the compact form: ``W_i J_i`` as one ``(6, 12, N)``
    contraction, then its Gram."""
    RP, tP, rc, rt, Jc = _pose_rows_compact(X, Y, D)
    J = _jacobian_compact(RP, tP, Jc)
    r = jnp.concatenate([rc, rt])  # (6, N)
    Wt = jnp.transpose(W, (1, 2, 0))  # (6, 6, N)
    Jw = jnp.sum(Wt[:, :, None, :] * J[None], axis=1)
    rw = jnp.sum(Wt * r[None], axis=1)
    H = jnp.sum(jnp.sum(Jw[:, :, None, :] * Jw[:, None, :, :], axis=-1), axis=0)
    g = jnp.sum(jnp.sum(Jw * rw[:, None, :], axis=-1), axis=0)
    return r.T, H, g


def _normal_equations_whitened(X, Y, D, W):
    """:func:`normal_equations` with a whitening matrix ``W`` ``(N, 6, 6)`` per pose: the dense
    weighted Jacobian rows ``W_i J_i`` (6 x 12 per pose, structure of arrays), then their Gram."""
    RP, tP, rc, rt, Jc = _pose_rows(X, Y, D)
    A = _mm(Jc, _t(RP))
    Bt = _hat(tP)
    one = jnp.ones_like(rt[0])
    # Unweighted rows of each pose's Jacobian; None for an exact zero (skipped below).
    rows = [list(A[i]) + [None] * 3 + [-Jc[i][j] for j in range(3)] + [None] * 3 for i in range(3)]
    rows += [
        [-Bt[i][j] for j in range(3)]
        + [one if j == i else None for j in range(3)]
        + [None] * 3
        + [-RP[i][j] for j in range(3)]
        for i in range(3)
    ]
    r = list(rc) + list(rt)
    Jw = [
        [
            sum((W[:, k, j] * rows[j][c] for j in range(6) if rows[j][c] is not None), 0.0)
            for c in range(NUM_PARAMS)
        ]
        for k in range(6)
    ]
    rw = [sum(W[:, k, j] * r[j] for j in range(6)) for k in range(6)]
    H = [[None] * NUM_PARAMS for _ in range(NUM_PARAMS)]
    for a in range(NUM_PARAMS):
        for b in range(a, NUM_PARAMS):
            H[a][b] = H[b][a] = jnp.sum(sum(Jw[k][a] * Jw[k][b] for k in range(6)))
    g = jnp.stack([jnp.sum(sum(Jw[k][a] * rw[k] for k in range(6))) for a in range(NUM_PARAMS)])
    return jnp.stack(r, -1), jnp.stack([jnp.stack(row) for row in H]), g


def _blocks(H00, H01, H02, H03, H11, H13, H22, H33):
    """The ``12 x 12`` ``H`` of ``[dx_rot, dx_trans, dy_rot, dy_trans]`` from its nonzero 3 x 3
    blocks (``dx_trans``-``dy_rot`` and ``dy_rot``-``dy_trans`` are zero for this residual)."""
    Z = jnp.zeros_like(H00)
    return jnp.block(
        [[H00, H01, H02, H03], [H01.T, H11, Z, H13], [H02.T, Z, H22, Z], [H03.T, H13.T, Z, H33]]
    )


def _normal_equations_diagonal(X, Y, D, w):
    """:func:`normal_equations` with per-component weights ``w`` ``(N, 6)``."""
    RP, tP, rR, rt, Jli = _pose_rows(X, Y, D)
    RPt = _t(RP)
    wr = tuple(w[:, i] for i in range(3))
    wt = tuple(w[:, 3 + i] for i in range(3))
    A = _mm(Jli, RPt)
    Bt = _hat(tP)
    # (rR, Jli: the camera-frame rotation residual and R_C Jl^-1.)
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
    H = _blocks(H00, H01, H02, H03, H11, H13, H22, H33)
    g = jnp.concatenate(
        [
            tv(a, er) + tv(b, et),
            jnp.stack([jnp.sum(wt[i] * et[i]) for i in range(3)]),
            -tv(ly, er),
            -tv(q, et),
        ]
    )
    return jnp.stack(list(rR) + list(rt), -1), H, g


def _normal_equations_compact(X, Y, D, w):
    """:func:`_normal_equations_diagonal` in the compact form (:func:`_pose_rows_compact`): each
    of the 4 x 4 blocks of ``H`` is one reduction over the nonzero 3 x 3 blocks of the weighted
    rows. Quicker to compile (one 20-pose ``hand_eye``: XLA 4.6 -> 3.3 s) and 1.5x slower to run
    batched (6.6 -> 10.4 us per problem and evaluation, 1000 x 20): the form for single
    problems."""
    RP, tP, rR, rt, Jli = _pose_rows_compact(X, Y, D)
    wr, wt = w[:, :3].T, w[:, 3:].T  # (3, N)
    # Weighted blocks of each pose's Jacobian rows: a = Wr Jl^-1 R_P^T (dx rotation), ly = Wr Jl^-1
    # (dy rotation, sign folded below), b = -Wt [t_P]x (dx rotation), q = Wt R_P (dy translation,
    # sign folded below); the dx translation block of the translation rows is Wt itself.
    a = wr[:, None] * _smm(Jli, jnp.swapaxes(RP, 0, 1))
    ly = wr[:, None] * Jli
    b = -wt[:, None] * _shat(tP)
    q = wt[:, None] * RP
    er, et = wr * rR, wt * rt

    def gram(P, Q):  # sum over poses and rows of P^T Q
        return jnp.sum(jnp.sum(P[:, :, None, :] * Q[:, None, :, :], axis=-1), axis=0)

    def tv(P, v):  # sum over poses and rows of P^T v
        return jnp.sum(jnp.sum(P * v[:, None, :], axis=-1), axis=0)

    ab = jnp.concatenate([a, b])  # all rows of the dx rotation columns
    H00 = gram(ab, ab)
    H01 = jnp.sum(b * wt[:, None, :], axis=2).T
    H02 = -gram(a, ly)
    H03 = -gram(b, q)
    H11 = jnp.diag(jnp.sum(wt * wt, axis=1))
    H13 = -jnp.sum(wt[:, None, :] * q, axis=2)
    H22 = gram(ly, ly)
    H33 = gram(q, q)
    H = _blocks(H00, H01, H02, H03, H11, H13, H22, H33)
    g = jnp.concatenate(
        [
            tv(ab, jnp.concatenate([er, et])),
            jnp.sum(wt * et, axis=1),
            -tv(ly, er),
            -tv(q, et),
        ]
    )
    return jnp.concatenate([rR, rt]).T, H, g


def camera_residuals(X, Y, G, C):
    """``(N, 6)`` pose residuals in the camera frame, ``[Log(R_C R_P^T), t_C - t_P]``: the
    measurement error of ``T_cam_target`` as a left perturbation (what a camera's per-axis or full
    noise model describes); :func:`_motions.pose_residuals` with its rotation part turned by
    ``R_C``."""
    r = mo.pose_residuals(X, Y, G, C)
    return jnp.concatenate([mo.mv(C[:, :3, :3], r[:, :3]), r[:, 3:]], -1)


def residual_fn(x, args):
    """Residual function of the driver: ``x = {"X": Pose, "Y": Pose}``, ``args = (G, C, D)``
    (``D = pack(G, C)``, read only by the normal equations)."""
    G, C, _ = args
    return camera_residuals(x["X"].T, x["Y"].T, G, C)


def normal_fn(x, args, w):
    """Closed-form ``(r, H, g)`` for the driver (see :func:`normal_equations`)."""
    return normal_equations(x["X"].T, x["Y"].T, args[2], w)


def normal_fn_compact(x, args, w):
    """:func:`normal_fn` in the compact form (single problems: quicker to compile)."""
    return normal_equations(x["X"].T, x["Y"].T, args[2], w, compact=True)


# Noise models of the sensor pose (camera frame, [rotation, translation]) as the driver's
# (noise_groups, noise_adapt): the residual columns that share one estimated variance, or "full"
# (a 6x6 covariance); "auto" starts isotropic and lets the data's tests split the variances per
# axis ("auto_full": and correlate them), see least_squares(noise_adapt=).
_ISOTROPIC = (0, 0, 0, 1, 1, 1)
NOISE_MODELS = {
    "isotropic": (_ISOTROPIC, None),
    "per_axis": ((0, 1, 2, 3, 4, 5), None),
    "full": ("full", None),
    "auto": (_ISOTROPIC, "columns"),
    "auto_full": (_ISOTROPIC, "full"),
}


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


def whitening(cov, mask):
    """``(N, 6, 6)`` whitening matrices ``L_i^-1`` (``cov_i = L_i L_i^T``, Cholesky) of per-pose
    residual covariances ``(N, 6, 6)``, zero for the poses outside ``mask``."""
    # Plain-jnp Cholesky: a batched LAPACK call here can deadlock on a small CPU (README).
    Li = la.whitening_matrix(cov + 1e-300 * jnp.eye(6, dtype=cov.dtype))
    return Li * mask.astype(cov.dtype)[:, None, None]


def robot_jacobians(X, Y, G, C, eye_to_hand):
    """``(N, 6, 6)`` derivatives of the camera-frame residuals with respect to the robot pose
    ``T_base_gripper Exp(e)`` (``G Exp(e)`` eye-in-hand, ``Exp(-e) G`` eye-to-hand where ``G`` is
    its inverse), ``e = [rotation, translation]``."""
    from ..lie import _se3 as se3

    def one(Gi, Ci):
        def r(e):
            E = se3.exp(e)
            Gp = jnp.where(eye_to_hand, se3.inverse(E) @ Gi, Gi @ E)
            return camera_residuals(X, Y, Gp[None], Ci[None])[0]

        return jax.jacfwd(r)(jnp.zeros(6, G.dtype))

    return jax.vmap(one)(G, C)


def robot_covariances(X, Y, G, C, robot_noise, eye_to_hand, J=None):
    """``(N, 6, 6)`` covariance that the robot's own pose noise adds to each camera-frame residual
    (to first order): ``J_i S_G J_i^T`` with ``J_i`` from :func:`robot_jacobians` (or given) and
    ``S_G = diag(s_r^2 I, s_t^2 I)`` (isotropic, so a base-frame translation noise is the same)."""
    J = robot_jacobians(X, Y, G, C, eye_to_hand) if J is None else J
    s = jnp.concatenate([jnp.full(3, robot_noise[0] ** 2), jnp.full(3, robot_noise[1] ** 2)])
    return jnp.einsum("nik,k,njk->nij", J, s.astype(G.dtype), J)


def _camera_part(r, mask, robot_cov, floor):
    """Per-axis camera variances ``(6,)`` from residuals ``r`` ``(N, 6)`` with the robot's share
    ``robot_cov`` ``(N, 6, 6)`` taken out (moments: ``E r_k^2 = s_k^2 + (J S_G J^T)_kk``; 2 of the
    12 unknowns charged to each component), floored."""
    m = mask.astype(r.dtype)
    n = jnp.maximum(jnp.sum(m) - NUM_PARAMS / 6.0, 1.0)
    total = jnp.sum(m[:, None] * r * r, 0) / n
    robot = jnp.sum(m[:, None] * jnp.diagonal(robot_cov, axis1=-2, axis2=-1), 0) / jnp.maximum(
        jnp.sum(m), 1.0
    )
    return jnp.maximum(total - robot, floor**2)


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
    whitened: jax.Array  # (N, 6) the driver's weighted residuals at the estimate
    raw: jax.Array  # (N, 6) the unweighted ones, camera frame (camera_residuals: rad, length)


# The camera's estimated variance of a component is kept above this fraction of the component's
# mean square: with 25 poses the likelihood's optimum sometimes gives the robot's lever-arm share
# all of a component, and the camera variance at 0 weights that component by the robot share
# alone, far too much at poses where it is small (6 % of 200 simulated cells, errors 4-30x
# their bound with a 1e-3 floor; none with this one).
C_FLOOR = 0.25


def start_weights(
    G, C, X0, Y0, mask, noise, robot_noise, eye_to_hand, *, noise_kind: str, robot_known: bool
):
    """Residual weights at the start and the driver's noise options, for the noise model.

    ``noise_kind``: ``"sigmas"`` (``noise`` the 6 known standard deviations of the camera-frame
    residual), ``"covariance"`` (``noise`` ``(N, 6, 6)`` known covariances), or a key of
    :data:`NOISE_MODELS` (estimated), or ``"robot"``: the camera's per-axis variances and the
    robot's rotation noise estimated together at the start (the driver's ``noise_components``).
    With ``robot_known``, ``robot_noise = (s_r, s_t)`` of the robot poses enters each pose's
    covariance to first order (errors in variables marginalised:
    ``S_i = S_C + J_i S_G J_i^T`` at the start), the camera's per-axis variances estimated from the
    start residuals unless known, and the whitened problem solved once (``noise="estimate"`` then
    only scales the covariance).
    """
    m = mask.astype(G.dtype)
    scale = mo.length_scale(C[:, :3, 3])
    floor = jnp.array([1e-9] * 3 + [1e-9] * 3, G.dtype) * jnp.array([1.0] * 3 + [scale] * 3)
    if noise_kind == "robot" and not robot_known:
        # The camera's per-axis variances and the robot's rotation noise, estimated together by
        # the driver (noise_components): S_i = diag(c) + s_r^2 J_i^R J_i^R^T. The robot's
        # isotropic translation noise reaches the camera frame as R e_t, the same variance at
        # every pose: it is part of c (it cannot be told apart, and only the sum weighs).
        J_rot = robot_jacobians(X0, Y0, G, C, eye_to_hand)[..., :3]
        A = jnp.sum(J_rot[:, :, None, :] * J_rot[:, None, :, :], -1)
        return jnp.broadcast_to(m[:, None], (m.shape[0], 6)), dict(
            noise="estimate",
            noise_groups=(0, 1, 2, 3, 4, 5),
            noise_components=A[:, None],
            noise_relative_floor=C_FLOOR,
            noise_floor=floor,
        )
    if robot_known:
        J = robot_jacobians(X0, Y0, G, C, eye_to_hand)
        robot_cov = robot_covariances(X0, Y0, G, C, robot_noise, eye_to_hand, J)
        if noise_kind == "covariance":
            cam = noise
        else:
            var = (
                noise**2
                if noise_kind == "sigmas"
                else _camera_part(camera_residuals(X0, Y0, G, C), mask, robot_cov, floor)
            )
            cam = jnp.broadcast_to(jnp.diag(var), robot_cov.shape)
        known = noise_kind in ("sigmas", "covariance")
        return whitening(cam + robot_cov, mask), dict(noise="known" if known else "estimate")
    if noise_kind == "sigmas":
        return m[:, None] / noise[None, :], dict(noise="known")
    if noise_kind == "covariance":
        return whitening(noise, mask), dict(noise="known")
    w = block_weights(m, m / scale**2)
    groups, adapt = NOISE_MODELS[noise_kind]
    return w, dict(
        noise="estimate",
        noise_groups=groups,
        noise_adapt=adapt,
        # In weighted units: 1e-9 rad, 1e-9 * scale.
        noise_floor=jnp.full(6 if groups == "full" else max(groups) + 1, 1e-9, G.dtype),
    )


def refine(
    G,
    C,
    X0,
    Y0,
    mask,
    noise,
    *,
    noise_kind: str = "isotropic",
    robust=None,
    robust_threshold=None,
    robust_scale: bool = False,
    robot_noise=None,
    eye_to_hand=False,
    method: str = "lm",
    compact: bool = False,
) -> Refined:
    """Refine ``(X0, Y0)`` on the poses in ``mask`` with the driver.

    Args:
        noise, noise_kind, robot_noise: the noise model (:func:`start_weights`); estimated noise is
            estimated at the start (``noise_at="start"``: the start is a closed form of the data,
            so its gradient flows) with a median scale when ``robust_scale``.
        robust, robust_threshold: robust loss per pose (IRLS in the driver).
        compact: the normal equations' compact form (:func:`normal_equations`).
    """
    w, kw = start_weights(
        G,
        C,
        X0,
        Y0,
        mask,
        noise,
        robot_noise,
        eye_to_hand,
        noise_kind=noise_kind,
        robot_known=robot_noise is not None,
    )
    if "noise_groups" in kw:
        kw["noise_scale"] = "median" if robust_scale else "rms"
    sol = least_squares(
        residual_fn,
        {"X": Pose(X0), "Y": Pose(Y0)},
        (G, C, pack(G, C)),
        method=method,
        normal_equations=normal_fn_compact if compact else normal_fn,
        recentre=0,
        noise_at="start",
        weights=w,
        robust=robust,
        robust_threshold=robust_threshold,
        **kw,
    )
    X, Y = sol.x["X"], sol.x["Y"]
    res = unweighted_residuals(sol)
    if res is None:  # whitening matrices
        res = camera_residuals(X, Y, G, C)
    # Over the measurements used: a robust loss's rejected ones (weight < 0.1) left out.
    used = mask if robust is None else mask * (jax.lax.stop_gradient(sol.robust_weights) >= 0.1)
    rms_r, rms_t = stats.rms_rotation_translation(res, used)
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
        sol.residuals,
        res,
    )


def statistics(X, Y, G, C, w, mask, noise_known: bool):
    """``(cov, std, rank, condition, s2, rms_rot, rms_trans)`` of ``X`` at a given ``(X, Y)`` (for
    closed forms): the 6x6 marginal of ``s^2 (J^T W^T W J)^-1`` with the residual weights ``w``
    (``(N, 6)`` or ``(N, 6, 6)``), ``s^2 = 1`` (known noise) or ``|W r|^2 / (6 n - 12)``, and the
    residual RMS over ``mask``."""
    r, H, _ = normal_equations(X, Y, pack(G, C), w)
    rw = (jnp.einsum("nij,nj->ni", w, r) if w.ndim == 3 else r * w).ravel()
    dof = jnp.maximum(6.0 * jnp.sum(mask) - NUM_PARAMS, 1.0)
    s2 = jnp.array(1.0, H.dtype) if noise_known else jnp.sum(rw * rw) / dof
    cov, std, rank, cond = stats.covariance(stats.marginal_information(H, 6), s2)
    rms_r, rms_t = stats.rms_rotation_translation(r, mask)
    return cov, std, rank, cond, s2, rms_r, rms_t
