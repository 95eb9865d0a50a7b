"""Motion pairs for AX = XB: building them from absolute poses, screening them, residuals.

Conventions (docs/handeye.md, 'Frames and motions'): eye-in-hand ``A_ij = inv(G_i) G_j``, ``B_ij =
C_i inv(C_j)`` with ``G = T_base_gripper``, ``C = T_cam_target`` and ``X = T_gripper_cam``;
eye-to-hand uses ``inv(G)`` in place of ``G`` and gives ``X = T_base_cam``. Everything here works on
one problem (no batch dimension) and is jit/vmap/grad safe; the public functions vmap it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import _linalg as la
from ..lie import _se3 as se3, _so3 as so3
from ..solve import _status

SETUPS = ("eye_in_hand", "eye_to_hand")
PAIRS = ("all", "consecutive")


def pair_indices(n: int, pairs: str) -> tuple[np.ndarray, np.ndarray]:
    """Static pose indices ``(i, j)`` of the motions built from ``n`` poses.

    ``"all"``: every pair ``i < j`` (as OpenCV); ``"consecutive"``: ``(0, 1), (1, 2), ...``.
    """
    if pairs == "all":
        i, j = np.triu_indices(n, 1)
    elif pairs == "consecutive":
        i = np.arange(n - 1)
        j = i + 1
    else:
        raise ValueError(f"pairs must be one of {PAIRS}, got {pairs!r}")
    return i.astype(np.int32), j.astype(np.int32)


def robot_poses(T_base_gripper, eye_to_hand):
    """The poses ``G`` that enter ``G_i X C_i = Y``: ``T_base_gripper`` (eye-in-hand) or its inverse
    (eye-to-hand); ``eye_to_hand`` may be a traced boolean."""
    T = jnp.asarray(T_base_gripper)
    return jnp.where(eye_to_hand, se3.inverse(T), T)


class Motions(NamedTuple):
    """Motions ``A_k, B_k`` as unit quaternions (``w >= 0``) and translations: ``(M, 4)``, ``(M,
    3)``.

    The closed forms and the motion residuals work on this form: quaternion products and logs are
    elementwise, so thousands of problems of hundreds of motions stay cheap under ``vmap``.
    """

    qA: jax.Array
    tA: jax.Array
    qB: jax.Array
    tB: jax.Array


def from_matrices(A, B) -> Motions:
    """:class:`Motions` from ``(M, 4, 4)`` motion matrices."""
    return Motions(
        so3.from_matrix(A[..., :3, :3]),
        A[..., :3, 3],
        so3.from_matrix(B[..., :3, :3]),
        B[..., :3, 3],
    )


def from_poses(G, C, i, j) -> Motions:
    """:class:`Motions` ``A_ij = inv(G_i) G_j``, ``B_ij = C_i inv(C_j)`` from pose quaternions (one
    matrix-to-quaternion conversion per pose, then elementwise products per pair)."""
    qg, tg = so3.from_matrix(G[:, :3, :3]), G[:, :3, 3]
    qc, tc = so3.from_matrix(C[:, :3, :3]), C[:, :3, 3]
    qgi_inv = so3.conjugate(qg[i])
    qA = so3.canonical(so3.mul(qgi_inv, qg[j]))
    tA = so3.rotate(qgi_inv, tg[j] - tg[i])
    qB = so3.canonical(so3.mul(qc[i], so3.conjugate(qc[j])))
    tB = tc[i] - so3.rotate(qB, tc[j])
    return Motions(qA, tA, qB, tB)


def star(G, C, mask):
    """Motions from the first pose in ``mask`` to every pose, ``(N,)`` of them, and which are valid
    (in ``mask``, not the reference itself). They share the verdict of all pairs on parallel axes
    and on near-zero rotations, at ``1/N`` of the cost: the cheap screening of the ML form."""
    n = G.shape[0]
    k = jnp.argmax(mask)
    idx = jnp.arange(n)
    return from_poses(G, C, jnp.full(n, k), idx), mask.astype(bool) & (idx != k)


mm = la.mm  # a @ b for stacks of small matrices, unrolled (jaxcal._linalg.mm)


def mv(a, v):
    """``a @ v`` for stacks of 3x3 matrices and 3-vectors, unrolled."""
    return sum(a[..., :, k] * v[..., None, k] for k in range(a.shape[-1]))


# --------------------------------------------------------------------------------------------
# Screening: which motions carry rotation information, and do their axes span enough?
# --------------------------------------------------------------------------------------------


class Diagnosis(NamedTuple):
    """What the data offer for the rotation of X (one problem; arrays under vmap)."""

    num_motions: jax.Array  # motions considered (valid ones)
    num_rotating: jax.Array  # of those, rotating more than min_angle
    max_angle: jax.Array  # largest motion angle (rad)
    axis_spread: jax.Array  # effective angle between the rotation axes (rad), see axis_spread()
    main_axis: jax.Array  # dominant rotation axis (unit, in the A frame)
    code: jax.Array  # jaxcal.solve.status code: OK, WEAK, TOO_FEW or DEGENERATE


def axis_spread(axes, weights):
    """Effective angle spanned by unit rotation axes: ``2 atan(sqrt(l2 / l1))`` of the eigenvalues
    ``l1 >= l2`` of ``sum w n n^T``. Two equally weighted axes at angle ``g`` give exactly ``g``;
    parallel axes (planar or single-joint motion) give 0. Also returns the dominant axis."""
    S = jnp.einsum("m,mi,mj->ij", weights, axes, axes)
    evals, evecs = la.eigh(S, looped=True)  # looped: a small program (this runs once per problem)
    l1 = jnp.maximum(evals[2], 1e-300)
    l2 = jnp.maximum(evals[1], 0.0)
    return 2.0 * jnp.arctan(jnp.sqrt(l2 / l1)), evecs[:, 2]


def diagnose(m: Motions, valid, min_angle, min_axis_angle) -> tuple[jax.Array, Diagnosis]:
    """Screen motions: returns ``(rotating, diagnosis)`` where ``rotating`` marks the valid motions
    whose rotation exceeds ``min_angle``; the closed forms use only those. The status is
    ``TOO_FEW`` with fewer than 2 valid motions, ``DEGENERATE`` when fewer than 2 rotate (the
    rotation of X is not determined) and ``WEAK`` when all their axes are parallel within
    ``min_axis_angle`` (the translation along the common axis is poorly determined, the rest is
    not: the ML form answers with a covariance that shows it)."""
    q = m.qA
    v = q[:, 1:]
    s = jnp.linalg.norm(v, axis=-1)
    angle = 2.0 * jnp.arctan2(s, q[:, 0])
    valid = valid.astype(bool)
    rotating = valid & (angle >= min_angle)
    axes = v / jnp.where(s > 0, s, 1.0)[:, None]
    spread, main = axis_spread(axes, rotating.astype(q.dtype))
    n_valid = jnp.sum(valid)
    n_rot = jnp.sum(rotating)
    code = jnp.where(
        n_valid < 2,
        _status.TOO_FEW,
        jnp.where(
            n_rot < 2,
            _status.DEGENERATE,
            jnp.where(spread < min_axis_angle, _status.WEAK, _status.OK),
        ),
    ).astype(jnp.int32)
    diag = Diagnosis(n_valid, n_rot, jnp.max(jnp.where(valid, angle, 0.0)), spread, main, code)
    return rotating, diag


def degeneracy_message(diag: Diagnosis, min_angle: float, min_axis_angle: float, what: str) -> str:
    """Readable explanation of a (concrete, single-problem) diagnosis, with the motion to add."""
    n, n_rot = int(diag.num_motions), int(diag.num_rotating)
    code = int(diag.code)
    if code == _status.TOO_FEW:
        return (
            f"{what}: too few motions ({n}); AX=XB needs at least 2 motions (3 poses) "
            f"whose rotation "
            "axes are not parallel: add poses that rotate the gripper about different axes"
        )
    if n_rot < 2:
        return (
            f"{what}: near-zero rotations only: {n_rot} of {n} motions rotate more than "
            f"{np.degrees(min_angle):.3g} deg (largest "
            f"{np.degrees(float(diag.max_angle)):.3g} deg); "
            "translations alone do not determine X: add motions that rotate the gripper "
            "by 20 deg or "
            "more about at least two different axes"
        )
    axis = np.asarray(diag.main_axis)
    return (
        f"{what}: all rotation axes are parallel (spread "
        f"{np.degrees(float(diag.axis_spread)):.3g} deg "
        f"< min_axis_angle {np.degrees(min_axis_angle):.3g} deg; common axis "
        f"[{axis[0]:.3f} {axis[1]:.3f} {axis[2]:.3f}] in the robot motion frame): the "
        f"rotation about and "
        "the translation along that axis are not determined: add motions that rotate about a "
        "different axis (tilt the wrist 20 deg or more about an axis perpendicular to it)"
    )


# --------------------------------------------------------------------------------------------
# Residuals (one 6-vector per measurement: rotation (rad), translation (length))
# --------------------------------------------------------------------------------------------


def motion_residuals(X, m: Motions):
    """``[Log(R_B^T R_X^T R_A R_X), R_A t_X + t_A - R_X t_B - t_X]`` per motion, shape ``(M, 6)``:
    the rotation and translation parts of ``A X = X B``, the translation in the A frame."""
    RX, tX = X[:3, :3], X[:3, 3]
    qX = so3.from_matrix(RX)
    E = so3.mul(so3.conjugate(m.qB), so3.mul(so3.conjugate(qX), so3.mul(m.qA, qX)))
    trans = so3.rotate(m.qA, tX) + m.tA - mv(RX, m.tB) - tX
    return jnp.concatenate([so3.log(E), trans], -1)


def predicted_cam_target(X, Y, G):
    """``C_i = inv(X) inv(G_i) Y``: the sensor poses that ``X`` and ``Y`` predict."""
    return se3.inverse(X) @ se3.inverse(G) @ Y


def pose_residuals(X, Y, G, C):
    """Measured minus predicted ``T_cam_target``, ``[Log(R_pred^T R_meas), t_meas - t_pred]`` per
    pose, shape ``(N, 6)``: the sensor-noise residual of the absolute-pose form ``G_i X C_i =
    Y``."""
    P = predicted_cam_target(X, Y, G)
    Rp, tp = P[:, :3, :3], P[:, :3, 3]
    rot = so3.log_matrix(jnp.swapaxes(Rp, -1, -2) @ C[:, :3, :3])
    return jnp.concatenate([rot, C[:, :3, 3] - tp], -1)


def mean_pose(T, weights):
    """Weighted mean of poses: chordal mean rotation (nearest rotation to the weighted sum) and mean
    translation."""
    w = weights / jnp.maximum(jnp.sum(weights), 1e-300)
    R = la.nearest_rotation(jnp.sum(w[:, None, None] * T[:, :3, :3], 0))
    return se3.from_rt(R, jnp.sum(w[:, None] * T[:, :3, 3], 0))


def target_pose(X, G, C, weights):
    """``Y = T_base_target`` (eye-in-hand) averaged over ``G_i X C_i``."""
    return mean_pose(G @ X @ C, weights)


# --------------------------------------------------------------------------------------------
# Noise scale of residual blocks
# --------------------------------------------------------------------------------------------

# Median of the chi distribution with 3 degrees of freedom: |r| of a 3-vector with N(0, s^2)
# components has median 1.5382 s.
CHI3_MEDIAN = 1.5382


def noise_scale(res, mask, robust: bool, dof_params: int = 0, length_scale=1.0):
    """Per-component standard deviations ``(sigma_rot, sigma_trans)`` of ``(n, 6)`` residuals over
    the measurements in ``mask``: RMS with ``dof_params / 2`` parameters charged to each half, or
    the median of the block norms / 1.5382 when ``robust``. Floored at ``1e-9`` rad and
    ``1e-9 * length_scale``: noise-free data then give finite weights and whitened residuals far
    below 1 (round-off, not noise), so convergence tests stay meaningful."""
    mask = mask.astype(res.dtype)
    n = jnp.sum(mask)
    nr = jnp.linalg.norm(res[:, :3], axis=-1)
    nt = jnp.linalg.norm(res[:, 3:], axis=-1)
    if robust:
        big = jnp.finfo(res.dtype).max
        med = lambda u: jnp.nanmedian(jnp.where(mask > 0, u, jnp.nan))  # noqa: E731
        s_r = med(nr) / CHI3_MEDIAN
        s_t = med(nt) / CHI3_MEDIAN
        s_r = jnp.where(jnp.isfinite(s_r), s_r, big)
        s_t = jnp.where(jnp.isfinite(s_t), s_t, big)
    else:
        dof = jnp.maximum(3.0 * n - 0.5 * dof_params, 1.0)
        s_r = jnp.sqrt(jnp.sum(mask * nr**2) / dof)
        s_t = jnp.sqrt(jnp.sum(mask * nt**2) / dof)
    return jnp.maximum(s_r, 1e-9), jnp.maximum(s_t, 1e-9 * length_scale)


def length_scale(*t):
    """A typical length of the data: the largest translation component of the given ``(..., 3)``
    translation arrays; 1 when every translation is zero (rotation-only data carry no length unit,
    and a vanishing scale would make the translation weights infinite)."""
    big = jnp.max(jnp.stack([jnp.max(jnp.abs(v)) for v in t]))
    return jnp.where(big > 0, big, 1.0)


def block_weights(sigma_rot, sigma_trans, n, mask=None):
    """``(n, 6)`` residual weights ``1/sigma`` (``0`` for masked-out measurements)."""
    w = jnp.concatenate([jnp.full(3, 1.0 / sigma_rot), jnp.full(3, 1.0 / sigma_trans)])
    w = jnp.broadcast_to(w, (n, 6))
    if mask is not None:
        w = w * mask.astype(w.dtype)[:, None]
    return w
