"""Closed-form AX = XB solvers (docs/handeye.md, 'Closed forms for AX = XB'), one problem at a time,
jit/vmap/grad safe.

Every solver takes motions ``m`` (:class:`_motions.Motions`: quaternions and translations of
``A_k, B_k``) and weights ``w`` ``(M,)`` (0 drops a motion: the fixed-shape way of skipping tiny
rotations or outliers under jit) and returns ``X`` ``(4, 4)``.

Sign handling (docs/handeye.md, 'Pitfalls the implementation guards against'; OpenCV issue 24871):
quaternions are taken with ``w >= 0``; near 180 degrees that canonical sign is arbitrary, so the
quaternion methods (Tsai, Horaud, Daniilidis) and Park's rotation logs are aligned with a sign-free
reference rotation, the Andreff null vector, which has no sign or branch to choose. Tsai's
``tan(theta_X / 2)`` parametrisation is solved in the one of four pre-rotated frames (identity and
the half-turns about x, y, z) where that reference turns least, so an X near 180 degrees is as well
conditioned as any other.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import _linalg as la
from ..lie import _so3 as so3
from . import _motions as mo
from ._motions import Motions

METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")

_EYE3 = np.eye(3)  # numpy: no JAX computation at import


def _pose(R, t):
    top = jnp.concatenate([R, t[:, None]], -1)
    return jnp.concatenate([top, jnp.array([[0.0, 0.0, 0.0, 1.0]], dtype=top.dtype)], 0)


def translation(m: Motions, w, RX):
    """Least squares ``(R_A - I) t_X = R_X t_B - t_A`` (docs/handeye.md, 'Translation'); the normal
    matrix is ``sum w (R_A - I)^T (R_A - I) = sum w (2 I - R_A - R_A^T)``."""
    RA = la.quat_to_matrix(m.qA)
    rhs = mo.mv(RX, m.tB) - m.tA
    Rsum = jnp.sum(w[:, None, None] * RA, 0)
    N = 2.0 * jnp.sum(w) * _EYE3 - Rsum - Rsum.T
    b = jnp.sum(w[:, None] * (mo.mv(jnp.swapaxes(RA, -1, -2), rhs) - rhs), 0)
    return la.pinv_solve(N, b)


# --------------------------------------------------------------------------------------------
# Andreff (Kronecker, sign-free): also the reference rotation for the sign alignment.
# --------------------------------------------------------------------------------------------


def andreff_rotation(m: Motions, w):
    """Rotation from the null vector of the stacked ``I9 - R_A (x) R_B`` (row-major vec), rescaled
    by ``sign(det) |det|^(-1/3)`` and projected onto SO(3) (docs/handeye.md, 'Andreff').

    For rotations ``(R_A (x) R_B)^T (R_A (x) R_B) = I``, so the Gram matrix of the stack is
    ``2 sum(w) I - (S + S^T)`` with ``S = sum w R_A (x) R_B``: its null vector is the top
    eigenvector of ``S + S^T``.
    """
    RA = la.quat_to_matrix(m.qA).reshape(-1, 9)
    RB = la.quat_to_matrix(m.qB).reshape(-1, 9)
    # sum_m w RA[ij] RB[kl] as one (9 x M)(M x 9) product, then (ij, kl) -> (ik, jl).
    S = ((w[:, None] * RA).T @ RB).reshape(3, 3, 3, 3).transpose(0, 2, 1, 3).reshape(9, 9)
    # S + S^T has its eigenvalues in [-2 sum(w), 2 sum(w)], the null vector at the top: shifted by
    # 2 sum(w) it is positive semi-definite with that vector still on top.
    shifted = S + S.T + 2.0 * jnp.sum(w) * jnp.eye(9, dtype=S.dtype)
    return andreff_rotation_from_vector(la.top_eigenvector(shifted))


def andreff_rotation_from_vector(v):
    """Rotation from Andreff's null vector ``v ~ vec_r(R_X)`` (any scale and sign)."""
    M = v.reshape(3, 3)
    det = la.det3(M)
    # The sign and cube root in closed form: no fractional power of a negative number (issue 17986).
    scale = jnp.sign(det) / jnp.cbrt(jnp.maximum(jnp.abs(det), 1e-300))
    return la.nearest_rotation(scale * M)


def andreff(m: Motions, w):
    RX = andreff_rotation(m, w)
    return _pose(RX, translation(m, w, RX))


# --------------------------------------------------------------------------------------------
# Sign alignment against a reference rotation
# --------------------------------------------------------------------------------------------


def align_to(qA, qB, R_ref):
    """Flip each ``q_B`` (4- or 8-vector, rotation quaternion first) whose sign disagrees with
    ``q_A`` under the reference: ``q_A . (q_ref q_B q_ref^*) < 0``, the sign test that ``A = X B
    X^-1`` implies when ``R_ref ~ R_X`` (scalar parts equal, vector parts related by ``R_X``)."""
    dot = qA[:, 0] * qB[:, 0] + jnp.sum(qA[:, 1:4] * mo.mv(R_ref, qB[:, 1:4]), -1)
    return jnp.where((dot < 0.0)[:, None], -qB, qB)


# --------------------------------------------------------------------------------------------
# Tsai-Lenz
# --------------------------------------------------------------------------------------------

# Pre-rotations R0 = diag(d): identity and the half-turns about x, y and z (the Klein four-group),
# with quaternions 1, i, j, k. The scalar part of R0^T R_X's quaternion is the matching component of
# R_X's, and one of the four has |.| >= 1/2: in that frame R_X' turns by at most 120 degrees.
_KLEIN = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]])


def tsai_rotation(qA, qB, w, R_ref):
    """Tsai-Lenz rotation from sign-consistent quaternions ``(M, 4)`` (docs/handeye.md,
    'Tsai-Lenz').

    ``P = 2 sin(theta/2) n`` (twice the vector part); solve ``[P_A' + P_B]x x = P_B - P_A'`` for
    ``x = tan(theta_X'/2) n_X'`` by least squares in the pre-rotated frame ``R0`` where the
    reference ``R_ref`` turns least (``P_A' = R0^T P_A``), then ``R_X = R0 R_X'``: ``tan`` never
    sees 180 degrees.
    """
    PA, PB = 2.0 * qA[:, 1:], 2.0 * qB[:, 1:]
    d = jnp.asarray(_KLEIN)[jnp.argmax(jnp.abs(so3.from_matrix(R_ref)))]
    PAd = PA * d  # R0^T P_A for R0 = diag(d)
    c = PAd + PB
    # [c]x^T [c]x = |c|^2 I - c c^T and [c]x^T r = r x c.
    N = jnp.sum(w * jnp.sum(c * c, -1)) * _EYE3 - jnp.einsum("m,mi,mj->ij", w, c, c)
    b = jnp.sum(w[:, None] * jnp.cross(PB - PAd, c), 0)
    x = la.pinv_solve(N, b)
    P = 2.0 * x / jnp.sqrt(1.0 + x @ x)
    R = (1.0 - 0.5 * (P @ P)) * _EYE3 + 0.5 * (
        jnp.outer(P, P) + jnp.sqrt(jnp.maximum(4.0 - P @ P, 0.0)) * so3.hat(P)
    )
    return d[:, None] * R


def tsai(m: Motions, w):
    R_ref = andreff_rotation(m, w)
    RX = tsai_rotation(m.qA, align_to(m.qA, m.qB, R_ref), w, R_ref)
    return _pose(RX, translation(m, w, RX))


# --------------------------------------------------------------------------------------------
# Park-Martin
# --------------------------------------------------------------------------------------------


def park_rotation(m: Motions, w, R_ref=None):
    """``R_X = polar(M^T)`` with ``M = sum w beta alpha^T``, ``alpha = Log R_A``, ``beta = Log R_B``
    (docs/handeye.md, 'Park-Martin'), by SVD so a noisy ``det M < 0`` never gives a reflection. With
    ``R_ref``, a ``beta`` pointing against ``R_ref^T alpha`` (possible only near 180 degrees) is
    moved to the other branch of the logarithm, ``beta (1 - 2 pi / |beta|)``."""
    alpha = so3.log(m.qA)
    beta = so3.log(m.qB)
    if R_ref is not None:
        flip = jnp.sum(alpha * mo.mv(R_ref, beta), -1) < 0.0
        nb = jnp.linalg.norm(beta, axis=-1)
        other = beta * (1.0 - 2.0 * jnp.pi / jnp.where(nb > 0, nb, 1.0))[:, None]
        beta = jnp.where(flip[:, None], other, beta)
    M = jnp.einsum("m,mi,mj->ij", w, beta, alpha)
    return la.nearest_rotation(M.T)


def park(m: Motions, w):
    RX = park_rotation(m, w, andreff_rotation(m, w))
    return _pose(RX, translation(m, w, RX))


def park_unaligned(m: Motions, w):
    """Park without the sign reference (for minimal RANSAC samples, where it is not worth its
    cost)."""
    RX = park_rotation(m, w)
    return _pose(RX, translation(m, w, RX))


# --------------------------------------------------------------------------------------------
# Horaud-Dornaika
# --------------------------------------------------------------------------------------------


def _lmat(q):
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([w, -x, -y, -z], -1),
            jnp.stack([x, w, -z, y], -1),
            jnp.stack([y, z, w, -x], -1),
            jnp.stack([z, -y, x, w], -1),
        ],
        -2,
    )


def _rmat(q):
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([w, -x, -y, -z], -1),
            jnp.stack([x, w, z, -y], -1),
            jnp.stack([y, -z, w, x], -1),
            jnp.stack([z, y, -x, w], -1),
        ],
        -2,
    )


def horaud_rotation(qA, qB, w):
    """Unit ``q_X`` minimising ``sum w |q_A q_X - q_X q_B|^2``: the eigenvector of the smallest
    eigenvalue of ``sum w (L(q_A) - R(q_B))^T (L(q_A) - R(q_B))`` (docs/handeye.md,
    'Horaud-Dornaika')."""
    D = _lmat(qA) - _rmat(qB)
    N = jnp.einsum("m,mki,mkj->ij", w, D, D)
    _, evecs = la.eigh_ad(N)
    return la.quat_to_matrix(so3.canonical(evecs[:, 0]))


def horaud(m: Motions, w):
    RX = horaud_rotation(m.qA, align_to(m.qA, m.qB, andreff_rotation(m, w)), w)
    return _pose(RX, translation(m, w, RX))


# --------------------------------------------------------------------------------------------
# Daniilidis (dual quaternions)
# --------------------------------------------------------------------------------------------


def _dual(q, t):
    """Dual quaternions ``[q, q' = 1/2 (0, t) q]``."""
    qd = 0.5 * so3.mul(jnp.concatenate([jnp.zeros_like(t[:, :1]), t], -1), q)
    return jnp.concatenate([q, qd], -1)


def daniilidis_from_dual(dA, dB, w):
    """Daniilidis' SVD solution from sign-consistent dual quaternions ``(M, 8)`` (docs/handeye.md,
    'Daniilidis').

    Per motion the 6x8 block ``[[a-b, [a+b]x, 0, 0], [a'-b', [a'+b']x, a-b, [a+b]x]]`` acts on
    ``[q_X, q'_X]``; the two smallest right singular vectors ``v = [u; w]`` (from the 8x8 Gram
    matrix) are combined as ``l1 v1 + l2 v2`` under ``|q| = 1`` and ``q . q' = 0``. The quadratic
    ``l^T Q l = 0`` is solved in homogeneous form (no division by ``u1 . w1``, which vanishes for
    zero translations, ethz-asl issue 75); a slightly indefinite-by-noise ``Q`` is clamped.
    """
    a, ad = dA[:, 1:4], dA[:, 5:8]
    b, bd = dB[:, 1:4], dB[:, 5:8]
    z31 = jnp.zeros_like(a[:, :, None])
    z33 = jnp.zeros_like(so3.hat(a))
    top = jnp.concatenate([(a - b)[:, :, None], so3.hat(a + b), z31, z33], -1)
    bottom = jnp.concatenate(
        [(ad - bd)[:, :, None], so3.hat(ad + bd), (a - b)[:, :, None], so3.hat(a + b)], -1
    )
    S = jnp.concatenate([top, bottom], -2)  # (M, 6, 8)
    N = jnp.einsum("m,mki,mkj->ij", w, S, S)
    _, evecs = la.eigh_ad(N)
    v1, v2 = evecs[:, 0], evecs[:, 1]
    u1, w1, u2, w2 = v1[:4], v1[4:], v2[:4], v2[4:]
    Q = jnp.array([[u1 @ w1, 0.5 * (u1 @ w2 + u2 @ w1)], [0.5 * (u1 @ w2 + u2 @ w1), u2 @ w2]])
    P = jnp.array([[u1 @ u1, u1 @ u2], [u1 @ u2, u2 @ u2]])
    mu, V = la.eigh_ad(Q)
    m1, m2 = jnp.minimum(mu[0], 0.0), jnp.maximum(mu[1], 0.0)
    y_plus = jnp.array([jnp.sqrt(m2), jnp.sqrt(-m1)])
    y_minus = y_plus * jnp.array([1.0, -1.0])
    # Q == 0 (or clamped to 0): every combination satisfies the constraint; take the largest |q|.
    flat = (m2 - m1) <= 1e-300
    _, Pv = la.eigh_ad(P)
    cands = [jnp.where(flat, Pv[:, 1], V @ y) for y in (y_plus, y_minus)]
    vals = jnp.array([c @ P @ c for c in cands])
    lam = jnp.where(vals[0] >= vals[1], cands[0], cands[1])
    lam = lam / jnp.sqrt(jnp.maximum(lam @ P @ lam, 1e-300))
    q = lam[0] * u1 + lam[1] * u2
    qd = lam[0] * w1 + lam[1] * w2
    q = q / jnp.linalg.norm(q)
    qd = qd - (q @ qd) * q
    sign = jnp.where(q[0] < 0.0, -1.0, 1.0)
    q, qd = sign * q, sign * qd
    t = 2.0 * so3.mul(qd, so3.conjugate(q))[1:]
    return _pose(la.quat_to_matrix(q), t)


def daniilidis(m: Motions, w, R_ref=None):
    """Daniilidis on motions; the quaternion signs are aligned by ``R_ref`` (default: Andreff's
    rotation of the same motions)."""
    dA, dB = _dual(m.qA, m.tA), _dual(m.qB, m.tB)
    R_ref = andreff_rotation(m, w) if R_ref is None else R_ref
    return daniilidis_from_dual(dA, align_to(dA, dB, R_ref), w)


SOLVERS = {
    "tsai": tsai,
    "park": park,
    "horaud": horaud,
    "andreff": andreff,
    "daniilidis": daniilidis,
}


def solve(method, m: Motions, w):
    """``X`` by the named closed form, or by ``METHODS[method]`` for an integer (possibly traced)
    index: then one compiled program serves all five (``lax.switch`` runs only the chosen one)."""
    if isinstance(method, str):
        try:
            return SOLVERS[method](m, w)
        except KeyError:
            raise ValueError(
                f"closed-form method must be one of {METHODS}, got {method!r}"
            ) from None
    return jax.lax.switch(method, [SOLVERS[k] for k in METHODS], m, w)
