"""Cramér–Rao bound of hand-eye calibration under camera and robot noise, and the hard simulated
cells it is checked on (issue 14's acceptance harness).

Model (eye-in-hand; eye-to-hand replaces ``T_base_gripper`` by its inverse, docs/handeye.md):
``G_i X C_i = Y`` with unknowns ``X`` and the fixed target pose ``Y``. Both sensors are noisy:

- camera, in the camera frame: ``T_cam_target <- (R Exp(e_r), t + e_t)``, ``e = [e_r, e_t] ~ N(0,
  S_C)``; :func:`camera_noise_covariance` makes ``S_C = diag(s_r^2 I, s^2, s^2, (k s)^2)``, the
  optical axis being the camera's ``z`` (a PnP pose is ``k`` ~ 3 times less certain in depth);
- robot, in the gripper frame (right perturbation): ``T_base_gripper <- T_base_gripper exp(xi)``,
  ``xi = [xi_r, xi_t] ~ N(0, S_G)`` (``lie.se3.exp``; isotropic per group in the simulations).

The pose residual compares the measured camera pose with its prediction ``P_i = inv(X) inv(G_i) Y``
in the camera-noise coordinates, ``r_i = [Log(R_P^T R_C), t_C - t_P]`` (this module's own, the
same definition as ``handeye._motions.pose_residuals``). To first order ``r_i = J_i d + J_C e +
J_G xi`` with ``d = [dX, dY]`` the right tangents of ``X exp(dX)``, ``Y exp(dY)``, so the residual
has covariance ``S_i = J_C S_C J_C^T + J_G S_G J_G^T`` and the Fisher information of ``(X, Y)`` is
``F = sum_i J_i^T S_i^-1 J_i`` (all Jacobians by ``jax.jacfwd`` on the manifold, at the truth).
This marginalised form is algebraically the Schur complement of the information of ``(X, Y,
G_1..G_N)`` with the true robot poses as nuisance unknowns (the errors-in-variables bound); both
are the Fisher information of the Gaussian tangent-space noise above up to terms of relative order
``sigma^2`` (the curvature of SO(3)), i.e. exact at these noise levels. The bound on ``X`` is the
6x6 block ``[rx, ry, rz, tx, ty, tz]`` of ``F^-1`` (``Y`` marginalised), in the right tangent of
``X`` that ``jaxcal`` covariances use (docs/conventions.md).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .. import _linalg as la
from ..lie import _se3 as se3, _so3 as so3
from ..sim import hand_eye_problem
from ..solve._least_squares import least_squares
from ..solve._manifold import Pose

__all__ = [
    "HandEyeCells",
    "HandEyeCRB",
    "camera_noise_covariance",
    "robot_noise_covariance",
    "perturb_camera_poses",
    "perturb_robot_poses",
    "hand_eye_cells",
    "hand_eye_crb",
    "residual_jacobians",
    "cells_crb",
    "crb_weighted_fit",
    "cells_weighted_fit",
    "tangent_errors",
    "efficiency_ratio",
    "coverage_per_dof",
]

SETUPS = ("eye_in_hand", "eye_to_hand")


def _eye_to_hand(setup: str | bool | Array) -> bool | Array:
    """``setup`` as a boolean (True: eye-to-hand); booleans and traced arrays pass through."""
    if isinstance(setup, str):
        if setup not in SETUPS:
            raise ValueError(f"setup must be one of {SETUPS}, got {setup!r}")
        return setup == "eye_to_hand"
    return setup


# --------------------------------------------------------------------------------------------
# Noise
# --------------------------------------------------------------------------------------------


def camera_noise_covariance(
    rotation_sigma: float, lateral_sigma: float, depth_ratio: float = 3.0
) -> Float[Array, "6 6"]:
    """``(6, 6)`` covariance of the camera-pose noise ``[e_r (rad), e_t (length)]``, in the camera
    frame: ``diag(s_r^2, s_r^2, s_r^2, s^2, s^2, (depth_ratio s)^2)`` (optical axis ``z``)."""
    s = jnp.asarray(lateral_sigma, jnp.float64)
    r = jnp.asarray(rotation_sigma, jnp.float64)
    return jnp.diag(jnp.stack([r, r, r, s, s, depth_ratio * s]) ** 2)


def robot_noise_covariance(rotation_sigma: float, translation_sigma: float) -> Float[Array, "6 6"]:
    """``(6, 6)`` isotropic covariance of the robot-pose noise ``xi = [xi_r (rad), xi_t
    (length)]`` of ``T_base_gripper exp(xi)`` (gripper frame)."""
    r = jnp.asarray(rotation_sigma, jnp.float64)
    t = jnp.asarray(translation_sigma, jnp.float64)
    return jnp.diag(jnp.stack([r, r, r, t, t, t]) ** 2)


def _gaussian(key: Array, cov: Float[Array, "... 6 6"], shape: tuple[int, ...]) -> Array:
    """``shape + (6,)`` samples of ``N(0, cov)`` (``cov`` broadcast over ``shape``); a zero
    covariance gives zeros."""
    cov = jnp.broadcast_to(jnp.asarray(cov, jnp.float64), (*shape, 6, 6))
    # Cholesky of a PSD matrix with zero rows: shift by a tiny ridge relative to its scale; an
    # all-zero covariance (an exact sensor) gives L = 0.
    scale = jnp.max(jnp.abs(cov), axis=(-2, -1), keepdims=True)
    L = la.cholesky(cov + 1e-30 * jnp.where(scale > 0, scale, 1.0) * jnp.eye(6))
    L = jnp.where(scale > 0, L, 0.0)
    z = jax.random.normal(key, (*shape, 6), jnp.float64)
    return jnp.einsum("...ij,...j->...i", L, z)


def perturb_camera_poses(
    key: Array, T_cam_target: Float[ArrayLike, "... 4 4"], cov: Float[ArrayLike, "... 6 6"]
) -> Float[Array, "... 4 4"]:
    """Noisy camera poses ``(R Exp(e_r), t + e_t)``, ``[e_r, e_t] ~ N(0, cov)``: rotation noise on
    the right, translation noise added to ``t`` (which is in the camera frame), so ``cov`` is the
    covariance of the camera-frame pose error that :func:`hand_eye_crb` takes."""
    T = jnp.asarray(T_cam_target)
    e = _gaussian(key, cov, T.shape[:-2])
    return se3.from_rt(T[..., :3, :3] @ so3.exp_matrix(e[..., :3]), T[..., :3, 3] + e[..., 3:])


def perturb_robot_poses(
    key: Array, T_base_gripper: Float[ArrayLike, "... 4 4"], cov: Float[ArrayLike, "... 6 6"]
) -> Float[Array, "... 4 4"]:
    """Noisy robot poses ``T_base_gripper @ se3.exp(xi)``, ``xi ~ N(0, cov)``: the right
    perturbation, in the gripper frame."""
    T = jnp.asarray(T_base_gripper)
    return T @ se3.exp(_gaussian(key, cov, T.shape[:-2]))


# --------------------------------------------------------------------------------------------
# Simulated cells
# --------------------------------------------------------------------------------------------


class HandEyeCells(NamedTuple):
    """Batch of simulated hand-eye cells (``M`` cells of ``N`` stations, lengths in mm).

    ``T_base_gripper`` / ``T_cam_target`` ``(M, N, 4, 4)`` are the noisy measurements, ``*_true``
    the exact poses; ``X`` ``(M, 4, 4)`` is ``T_gripper_cam`` (eye-in-hand) or ``T_base_cam``
    (eye-to-hand), ``Y`` ``(M, 4, 4)`` is ``T_base_target`` or ``T_gripper_target``;
    ``camera_cov`` / ``robot_cov`` ``(6, 6)`` the noise that was simulated (see the module
    docstring); ``distance`` ``(M,)`` the nominal camera-to-target distance of each cell (mm).
    """

    T_base_gripper: Float[Array, "M N 4 4"]
    T_cam_target: Float[Array, "M N 4 4"]
    X: Float[Array, "M 4 4"]
    Y: Float[Array, "M 4 4"]
    T_base_gripper_true: Float[Array, "M N 4 4"]
    T_cam_target_true: Float[Array, "M N 4 4"]
    camera_cov: Float[Array, "6 6"]
    robot_cov: Float[Array, "6 6"]
    distance: Float[Array, " M"]
    setup: str


def hand_eye_cells(
    key: Array,
    num_cells: int,
    *,
    setup: str = "eye_in_hand",
    n_poses: int = 25,
    camera_cov: Float[ArrayLike, "6 6"] | None = None,
    robot_cov: Float[ArrayLike, "6 6"] | None = None,
    distance_range: tuple[float, float] = (0.3, 0.8),
    max_angle: float = 0.8,
) -> HandEyeCells:
    """``num_cells`` independent hand-eye cells with camera and robot noise, lengths in mm.

    The exact geometry is ``jaxcal.sim.hand_eye_problem``'s (noise-free; random ``X`` with any
    rotation and up to 100 mm offset, the camera looking at the target from a distance drawn
    uniformly in ``distance_range`` metres per cell, ``n_poses`` stations rotated about the target
    origin by up to ``max_angle`` rad about random axes, plus 20 mm / 3 deg jitter); the noise is
    then added by :func:`perturb_camera_poses` and :func:`perturb_robot_poses`. Defaults: camera
    0.05 deg, lateral 0.3 mm, depth 0.9 mm; robot 0.0005 rad, 0.3 mm (issue 14's condition).

    Args:
        key: ``jax.random`` key (the cells, the camera noise and the robot noise use split keys).
        num_cells: ``M``.
        setup: ``"eye_in_hand"`` or ``"eye_to_hand"``.
        n_poses: stations per cell ``N``.
        camera_cov, robot_cov: ``(6, 6)`` noise covariances ``[rot (rad), trans (mm)]``.
        distance_range: camera-to-target distance range in metres.
        max_angle: largest station rotation about the target (rad).

    Returns:
        :class:`HandEyeCells`.
    """
    if setup not in SETUPS:
        raise ValueError(f"setup must be one of {SETUPS}, got {setup!r}")
    if camera_cov is None:
        camera_cov = camera_noise_covariance(np.radians(0.05), 0.3, 3.0)
    if robot_cov is None:
        robot_cov = robot_noise_covariance(0.0005, 0.3)
    camera_cov = jnp.asarray(camera_cov, jnp.float64)
    robot_cov = jnp.asarray(robot_cov, jnp.float64)
    Tbg_meas, C_meas, X, Y, Tbg, C, dist = _cells(
        key,
        int(num_cells),
        jnp.asarray(setup == "eye_to_hand"),
        int(n_poses),
        camera_cov,
        robot_cov,
        float(distance_range[0]),
        float(distance_range[1]),
        float(max_angle),
    )
    return HandEyeCells(Tbg_meas, C_meas, X, Y, Tbg, C, camera_cov, robot_cov, 1000.0 * dist, setup)


@functools.partial(jax.jit, static_argnums=(1, 3, 6, 7, 8))
def _cells(key, num_cells, eye_to_hand, n_poses, camera_cov, robot_cov, lo, hi, max_angle):
    """The compiled body of :func:`hand_eye_cells` (one program for both setups: the eye-to-hand
    robot poses are the inverses of the eye-in-hand ``G``, as in ``hand_eye_problem``)."""
    k_cell, k_dist, k_cam, k_rob = jax.random.split(key, 4)
    dist = jax.random.uniform(k_dist, (num_cells,), jnp.float64, lo, hi)

    def one(k, d):
        p = hand_eye_problem(
            k, n_poses=n_poses, max_angle=max_angle, target_distance=d, scale=1000.0
        )
        return p.T_base_gripper_true, p.T_cam_target_true, p.X, p.Y

    G, C, X, Y = jax.vmap(one)(jax.random.split(k_cell, num_cells), dist)
    Tbg = jnp.where(eye_to_hand, se3.inverse(G), G)
    C_meas = perturb_camera_poses(k_cam, C, camera_cov)
    Tbg_meas = perturb_robot_poses(k_rob, Tbg, robot_cov)
    return Tbg_meas, C_meas, X, Y, Tbg, C, dist


# --------------------------------------------------------------------------------------------
# The bound
# --------------------------------------------------------------------------------------------


class HandEyeCRB(NamedTuple):
    """Cramér–Rao bound of one hand-eye cell (leading batch dimensions under ``vmap``).

    ``covariance`` ``(6, 6)``: the bound on ``X``'s right tangent ``[rot (rad), trans
    (length)]``, ``Y`` marginalised; ``std`` ``(6,)`` its sqrt-diagonal; ``information`` ``(12,
    12)`` the Fisher information of ``[dX, dY]``; ``joint_covariance`` ``(12, 12)`` its inverse;
    ``residual_covariance`` ``(N, 6, 6)`` the ``S_i`` of each pose residual.
    """

    covariance: Float[Array, "6 6"]
    std: Float[Array, " 6"]
    information: Float[Array, "12 12"]
    joint_covariance: Float[Array, "12 12"]
    residual_covariance: Float[Array, "N 6 6"]


def _residual(
    d: Float[Array, " 24"],
    X: Float[Array, "4 4"],
    Y: Float[Array, "4 4"],
    T_base_gripper: Float[Array, "4 4"],
    T_cam_target: Float[Array, "4 4"],
    eye_to_hand: bool | Array,
) -> Float[Array, " 6"]:
    """One pose residual ``[Log(R_P^T R_C), t_C - t_P]`` with every quantity perturbed by its own
    slice of ``d = [dX (6), dY (6), e_C (6), xi_G (6)]``: ``X exp(dX)``, ``Y exp(dY)``, the camera
    pose ``(R Exp(e_r), t + e_t)``, the robot pose ``T_base_gripper exp(xi)``."""
    Xp = X @ se3.exp(d[0:6])
    Yp = Y @ se3.exp(d[6:12])
    Rc = T_cam_target[:3, :3] @ so3.exp_matrix(d[12:15])
    tc = T_cam_target[:3, 3] + d[15:18]
    Tbg = T_base_gripper @ se3.exp(d[18:24])
    G = jnp.where(eye_to_hand, se3.inverse(Tbg), Tbg)
    P = se3.inverse(Xp) @ se3.inverse(G) @ Yp
    rot = so3.log_matrix(P[:3, :3].T @ Rc)
    return jnp.concatenate([rot, tc - P[:3, 3]])


def residual_jacobians(
    X: Float[ArrayLike, "4 4"],
    Y: Float[ArrayLike, "4 4"],
    T_base_gripper: Float[ArrayLike, "N 4 4"],
    T_cam_target: Float[ArrayLike, "N 4 4"],
    setup: str = "eye_in_hand",
) -> tuple[Float[Array, "N 6 12"], Float[Array, "N 6 6"], Float[Array, "N 6 6"]]:
    """``(J, J_C, J_G)`` per pose at the given poses: Jacobians of the pose residual in the right
    tangents of ``[X, Y]``, in the camera-noise coordinates and in the robot-pose right tangent
    (``jax.jacfwd``). ``setup`` may also be a (traced) boolean, True for eye-to-hand."""
    e2h = _eye_to_hand(setup)
    X, Y = jnp.asarray(X, jnp.float64), jnp.asarray(Y, jnp.float64)

    def one(Tbg, C):
        return jax.jacfwd(_residual)(jnp.zeros(24), X, Y, Tbg, C, e2h)

    Jall = jax.vmap(one)(jnp.asarray(T_base_gripper), jnp.asarray(T_cam_target))
    return Jall[..., :12], Jall[..., 12:18], Jall[..., 18:24]


def hand_eye_crb(
    X: Float[ArrayLike, "4 4"],
    Y: Float[ArrayLike, "4 4"],
    T_base_gripper: Float[ArrayLike, "N 4 4"],
    T_cam_target: Float[ArrayLike, "N 4 4"],
    camera_cov: Float[ArrayLike, "*N 6 6"],
    robot_cov: Float[ArrayLike, "*N 6 6"] | None = None,
    setup: str = "eye_in_hand",
) -> HandEyeCRB:
    """Cramér–Rao bound on ``X`` from the true poses of one cell and the true noise covariances.

    Args:
        X, Y: true ``(4, 4)`` unknowns (``T_gripper_cam`` / ``T_base_target`` eye-in-hand,
            ``T_base_cam`` / ``T_gripper_target`` eye-to-hand).
        T_base_gripper, T_cam_target: the exact ``(N, 4, 4)`` poses (forward kinematics and the
            camera's view of the target) at the ``N`` stations.
        camera_cov: ``(6, 6)`` or per pose ``(N, 6, 6)`` covariance of the camera noise ``[e_r,
            e_t]`` of ``(R Exp(e_r), t + e_t)`` (camera frame).
        robot_cov: the same for ``xi`` of ``T_base_gripper exp(xi)`` (gripper frame); ``None``: an
            exact robot.
        setup: ``"eye_in_hand"`` or ``"eye_to_hand"`` (or a boolean, True for eye-to-hand, which
            may be traced).

    Returns:
        :class:`HandEyeCRB` (``vmap`` it over cells).
    """
    J, JC, JG = residual_jacobians(X, Y, T_base_gripper, T_cam_target, setup)
    n = J.shape[0]
    SC = jnp.broadcast_to(jnp.asarray(camera_cov, jnp.float64), (n, 6, 6))
    S = JC @ SC @ jnp.swapaxes(JC, -1, -2)
    if robot_cov is not None:
        SG = jnp.broadcast_to(jnp.asarray(robot_cov, jnp.float64), (n, 6, 6))
        S = S + JG @ SG @ jnp.swapaxes(JG, -1, -2)
    W = la.spd_inverse(S)  # plain jnp: these run vmapped over cells (no batched LAPACK)
    F = jnp.einsum("nri,nrs,nsj->ij", J, W, J)
    F = 0.5 * (F + F.T)
    # Scale to unit diagonal before inverting: radians beside millimetres.
    d = 1.0 / jnp.sqrt(jnp.diagonal(F))
    cov = d[:, None] * la.spd_inverse(d[:, None] * F * d[None, :]) * d[None, :]
    cov = 0.5 * (cov + cov.T)
    cX = cov[:6, :6]
    return HandEyeCRB(cX, jnp.sqrt(jnp.diagonal(cX)), F, cov, S)


# --------------------------------------------------------------------------------------------
# A reference estimator at the bound, and the statistics
# --------------------------------------------------------------------------------------------


def crb_weighted_fit(
    X0: Float[ArrayLike, "4 4"],
    Y0: Float[ArrayLike, "4 4"] | None,
    T_base_gripper: Float[ArrayLike, "N 4 4"],
    T_cam_target: Float[ArrayLike, "N 4 4"],
    residual_cov: Float[ArrayLike, "N 6 6"],
    setup: str = "eye_in_hand",
    steps: int = 8,
) -> tuple[Float[Array, "4 4"], Float[Array, "4 4"]]:
    """Generalised least squares ``min sum_i r_i^T S_i^-1 r_i`` over ``(X, Y)`` by Gauss–Newton from
    ``(X0, Y0)`` on :func:`jaxcal.solve.least_squares` (at most ``steps`` steps; right
    perturbations); ``Y0=None`` starts ``Y`` at the chordal mean of ``G_i X0 C_i``.

    With ``S_i`` the true residual covariances (:attr:`HandEyeCRB.residual_covariance`) this is an
    oracle: the maximum-likelihood estimate for known noise of both sensors, whose covariance
    reaches the bound up to terms of second order in the noise. It is a reference for the harness,
    not a calibration method (``jaxcal.hand_eye`` is that). ``setup`` as in :func:`hand_eye_crb`.

    Returns:
        ``(X, Y)`` ``(4, 4)`` each.
    """
    e2h = _eye_to_hand(setup)
    Tbg, C = jnp.asarray(T_base_gripper), jnp.asarray(T_cam_target)
    W = la.whitening_matrix(jnp.asarray(residual_cov))  # W^T W = S^-1
    X0 = jnp.asarray(X0)
    if Y0 is None:
        G = jnp.where(e2h, se3.inverse(Tbg), Tbg)
        T = G @ X0 @ C
        Y0 = se3.from_rt(so3.project(jnp.mean(T[:, :3, :3], 0)), jnp.mean(T[:, :3, 3], 0))

    def residual(x, data):
        G_, C_ = data
        zero = jnp.zeros(24, X0.dtype)
        return jax.vmap(lambda T, Cm: _residual(zero, x["X"].T, x["Y"].T, T, Cm, e2h))(G_, C_)

    # Whitened blocks W r_i (so |W r|^2 = r^T S^-1 r); the weights are known: no noise scale.
    sol = least_squares(
        residual,
        {"X": Pose(X0), "Y": Pose(jnp.asarray(Y0))},
        (Tbg, C),
        method="gn",
        weights=W,
        noise="known",
        recentre=0,
        max_steps=steps,
    )
    return sol.x["X"], sol.x["Y"]


def tangent_errors(
    X_est: Float[ArrayLike, "... 4 4"], X_true: Float[ArrayLike, "... 4 4"]
) -> Float[Array, "... 6"]:
    """Right-tangent errors ``log(inv(X_true) X_est)``, ``[rot (rad), trans (length)]``."""
    return se3.local(jnp.asarray(X_true), jnp.asarray(X_est))


def efficiency_ratio(
    errors: Float[ArrayLike, "M 6"], crb: Float[ArrayLike, "M 6 6"]
) -> tuple[float, np.ndarray]:
    """How far an estimator's errors are from the bound, over ``M`` cells with their own bounds.

    Each cell's error is whitened by its own bound, ``z = L^-1 e`` with ``CRB = L L^T``, and the
    ratio is the RMS of all whitened components, ``sqrt(mean_cells(e^T CRB^-1 e) / 6)``: 1.0 for
    an efficient estimator (``E[e^T CRB^-1 e] = 6``), above 1 by the factor its errors exceed the
    bound.
    Cells with non-finite errors count as infinite.

    Returns:
        ``(ratio, per_dof)``: the overall ratio and ``(6,)`` RMS of ``e_k / sqrt(CRB_kk)`` per
        degree of freedom (the same idea dof by dof, without whitening).
    """
    e = np.asarray(errors, float)
    P = np.asarray(crb, float)
    L = np.linalg.cholesky(P)
    z = np.linalg.solve(L, e[..., None])[..., 0]
    nees = np.sum(z**2, -1)
    nees = np.where(np.isfinite(nees), nees, np.inf)
    per = e / np.sqrt(np.diagonal(P, axis1=-2, axis2=-1))
    per = np.where(np.isfinite(per), per, np.inf)
    return float(np.sqrt(np.mean(nees) / 6.0)), np.sqrt(np.mean(per**2, 0))


def coverage_per_dof(errors: Float[ArrayLike, "M 6"], std: Float[ArrayLike, "M 6"]) -> np.ndarray:
    """``(6,)`` fraction of cells with ``|e_k| < std_k`` (0.683 for a correct Gaussian 1-sigma);
    a non-finite error or std counts as outside."""
    e, s = np.abs(np.asarray(errors, float)), np.asarray(std, float)
    inside = np.isfinite(e) & np.isfinite(s) & (e < s)
    return inside.mean(0)


@jax.jit
def _crb_batch(X, Y, Tbg, C, camera_cov, robot_cov, setup):
    return jax.vmap(lambda x, y, g, c: hand_eye_crb(x, y, g, c, camera_cov, robot_cov, setup))(
        X, Y, Tbg, C
    )


def cells_crb(cells: HandEyeCells) -> HandEyeCRB:
    """:func:`hand_eye_crb` of every cell of a :class:`HandEyeCells` batch (one compiled call, from
    the true poses and the simulated covariances); fields gain a leading ``(M,)``."""
    return _crb_batch(
        cells.X,
        cells.Y,
        cells.T_base_gripper_true,
        cells.T_cam_target_true,
        cells.camera_cov,
        cells.robot_cov,
        jnp.asarray(_eye_to_hand(cells.setup)),
    )


@jax.jit
def _fit_batch(X0, Tbg, C, S, eye_to_hand):
    return jax.vmap(lambda x, g, c, s: crb_weighted_fit(x, None, g, c, s, eye_to_hand))(
        X0, Tbg, C, S
    )


def cells_weighted_fit(
    cells: HandEyeCells, X0: Float[ArrayLike, "M 4 4"], crb: HandEyeCRB
) -> tuple[Float[Array, "M 4 4"], Float[Array, "M 4 4"]]:
    """:func:`crb_weighted_fit` of every cell from ``X0`` with the true residual covariances of
    ``crb`` (:func:`cells_crb`): the oracle reference of the harness, one compiled call."""
    return _fit_batch(
        jnp.asarray(X0),
        cells.T_base_gripper,
        cells.T_cam_target,
        crb.residual_covariance,
        jnp.asarray(_eye_to_hand(cells.setup)),
    )
