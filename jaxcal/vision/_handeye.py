"""Hand-eye calibration from pixels: maximum likelihood over the reprojection error of every
corner."""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .. import _checks, _linalg as la
from ..lie import _se3 as se3
from ..solve import Pose, least_squares
from ..solve._result import Result, Statistics, pose_lines
from ._calibrate import check_observations, masked_stats, param_lines
from ._camera import PARAM_NAMES, Camera, project_params
from ._pnp import _solve_pnp

__all__ = ["ReprojectionHandEyeResult", "reprojection_hand_eye", "reprojection_robot_world"]

SETUPS = ("eye_in_hand", "eye_to_hand")


class ReprojectionHandEyeResult(Result):
    """Result of :func:`reprojection_hand_eye` (leading batch dimensions when vmapped).

    Attributes:
        X: ``(4, 4)`` ``T_gripper_cam`` (eye-in-hand) or ``T_base_cam`` (eye-to-hand).
        Y: ``(4, 4)`` the fixed target pose: ``T_base_target`` (eye-in-hand) or ``T_gripper_target``
            (eye-to-hand), so that ``T_cam_target_i = inv(X) inv(G_i) Y`` with ``G_i =
            T_base_gripper_i`` (eye-in-hand) or its inverse (eye-to-hand).
        camera: the camera (refined when ``refine_intrinsics``).
        covariance: ``(12, 12)``, or ``(21, 21)`` with intrinsics: right-perturbation tangents of
            ``X`` then ``Y`` (``[rotation rad, translation]``, docs/conventions.md) then the 9
            camera parameters (:data:`PARAM_NAMES`; zero rows for fixed ones). Scaled by the
            estimated pixel noise.
        std: square roots of its diagonal.
        rms_px: reprojection RMS per observed corner (px); ``per_image_rms_px`` ``(N,)``.
        num_corners: ``(N,)`` corners used per image.
        noise_variance: ``s^2`` per pixel coordinate; rank, condition (of the solve's ``J^T J``,
            fixed parameters left out), num_steps, status_code: :class:`jaxcal.solve.Result`.
        fixed: camera parameters held with ``refine_intrinsics``.
    """

    X: Float[Array, "4 4"]
    Y: Float[Array, "4 4"]
    camera: Camera
    rms_px: Float[Array, ""]
    per_image_rms_px: Float[Array, " N"]
    num_corners: Int[Array, " N"]
    setup: str = eqx.field(static=True, default="eye_in_hand")
    refine_intrinsics: bool = eqx.field(static=True, default=False)
    fixed: tuple[str, ...] = eqx.field(static=True, default=())

    def title(self) -> str:
        return "reprojection hand-eye"

    def _summary_lines(self) -> list[str]:
        std = np.asarray(self.std)
        names = (
            ("X = T_gripper_cam:", "Y = T_base_target:")
            if self.setup == "eye_in_hand"
            else ("X = T_base_cam:", "Y = T_gripper_target:")
        )
        lines = [
            f"{self.title()} ({self.setup})   status: {self.status}   steps: {int(self.num_steps)}",
            f"images: {len(np.asarray(self.num_corners))}   corners: "
            f"{int(np.sum(self.num_corners))}"
            f"   reprojection rms: {float(self.rms_px):.4f} px",
        ]
        for k, (name, T) in enumerate(zip(names, (self.X, self.Y), strict=True)):
            lines += pose_lines(name, T, std[6 * k : 6 * k + 6], self.unit, matrix=False)
        n_free = 12
        if self.refine_intrinsics:
            lines.append("camera:")
            lines += param_lines(self.camera.params, std[12:], self.fixed)
            n_free += 9 - len(self.fixed)
        lines.append(self.rank_line(n_free))
        return lines


def _residual(x, args):
    Ginv, pixels, maskf, points, base, free, scale = args
    params = base if free is None else base.at[free].set(x["intrinsics"] * scale)
    # T_cam_target_i = inv(X) inv(G_i) Y
    C = se3.inverse(x["X"].T)[None] @ Ginv @ x["Y"].T[None]
    p_cam = jnp.einsum("nij,pj->npi", C[:, :3, :3], points) + C[:, None, :3, 3]
    return ((project_params(params, p_cam) - pixels) * maskf[..., None]).reshape(-1, 2)


def _start(T_bg, pixels, mask, points, camera, setup, eager):
    """``(X0, Y0)``: per-image PnP (homography of the undistorted corners) then pose-based
    ``jaxcal.hand_eye(method="lm")``; eagerly, images with fewer than 6 corners are left out."""
    from ..handeye import hand_eye

    C = _solve_pnp(pixels, mask, points, camera, refine=False).T_cam_target
    if eager:
        keep = np.asarray(mask).sum(-1) >= 6
        if keep.sum() < 3:
            raise ValueError(
                "reprojection_hand_eye: fewer than 3 images with >= 6 corners to start from; "
                "give X0 and Y0"
            )
        T_bg, C = np.asarray(T_bg)[keep], np.asarray(C)[keep]
    X = hand_eye(T_bg, C, setup=setup, method="lm").X
    return X, target_pose(X, T_bg, C, setup)


@partial(jax.jit, static_argnums=3)
def target_pose(X, T_base_gripper, T_cam_target, setup: str = "eye_in_hand"):
    """``Y`` implied by ``X`` and the poses, ``G_i X C_i = Y``: chordal mean of the rotations, mean
    of the translations (``(..., N, 4, 4)`` poses, any batch)."""
    G = T_base_gripper if setup == "eye_in_hand" else se3.inverse(T_base_gripper)
    Ys = G @ jnp.asarray(X)[..., None, :, :] @ T_cam_target
    R = jnp.vectorize(la.nearest_rotation, signature="(3,3)->(3,3)")(jnp.sum(Ys[..., :3, :3], -3))
    return se3.from_rt(R, jnp.mean(Ys[..., :3, 3], -2))


def reprojection_hand_eye(
    T_base_gripper: Float[Array, "N 4 4"],
    pixels: Float[Array, "N P 2"],
    mask,
    points: Float[Array, "P 3"],
    camera: Camera,
    *,
    setup: str = "eye_in_hand",
    refine_intrinsics: bool = False,
    fixed: Sequence[str] = (),
    robust: str | None = None,
    robust_threshold: float | None = None,
    X0=None,
    Y0=None,
    max_steps: int = 100,
    unit: str = "",
) -> ReprojectionHandEyeResult:
    """Hand-eye ``X`` and the target pose ``Y`` (and optionally the camera) from the target corners
    seen at each robot station: one 2-D residual per observed corner, in pixels,
    ``project(camera, inv(X) inv(G_i) Y, points_j) - pixels_ij``, minimised by
    :func:`jaxcal.least_squares` (maximum likelihood under i.i.d. pixel noise).

    This is also the robot-world form ``A_i X = Y B_i`` with ``B_i`` the (never computed) camera
    poses: ``Y`` is the target (world) pose in the base (eye-in-hand) or gripper (eye-to-hand)
    frame.

    Args:
        T_base_gripper: ``(N, 4, 4)`` robot poses (same length unit as ``points``).
        pixels: ``(N, P, 2)`` detected corners; ``mask``: ``(N, P)`` bool (fixed shapes, masked
            corners carry no residual).
        points: ``(P, 3)`` target points (``Target.points``).
        camera: :class:`Camera` (the start of the intrinsics with ``refine_intrinsics``).
        setup: ``"eye_in_hand"`` (``X = T_gripper_cam``, ``Y = T_base_target``) or ``"eye_to_hand"``
            (``X = T_base_cam``, ``Y = T_gripper_target``).
        refine_intrinsics: also estimate the 9 camera parameters (less ``fixed`` ones).
        robust, robust_threshold: ``"huber"``/``"cauchy"`` per corner; the threshold in pixels
            (default: 1.345 / 2.385 times the robust scale of the starting residuals).
        X0, Y0: start; by default per-image PnP then pose-based ``jaxcal.hand_eye(method="lm")``.
        max_steps: optimiser steps; unit: length unit for ``summary()``.

    Returns:
        :class:`ReprojectionHandEyeResult`. Jit/vmap-able (then give or let it compute the start
        from every image) and differentiable with respect to the data through the driver.
    """
    if setup not in SETUPS:
        raise ValueError(f"reprojection_hand_eye: setup must be one of {SETUPS}, got {setup!r}")
    if not isinstance(camera, Camera):
        raise TypeError(
            f"reprojection_hand_eye: camera must be a jaxcal.vision.Camera, got "
            f"{type(camera).__name__}"
        )
    bad = [f for f in fixed if f not in PARAM_NAMES]
    if bad:
        raise ValueError(f"reprojection_hand_eye: fixed names {bad} not in {PARAM_NAMES}")
    pixels, mask, points = check_observations("reprojection_hand_eye", pixels, mask, points)
    eager = not _checks.is_traced(T_base_gripper, pixels, mask, points, camera, X0, Y0)
    T_bg = jnp.asarray(T_base_gripper, pixels.dtype)
    if eager:
        _checks.check_poses("T_base_gripper", T_bg, min_count=3)
        if T_bg.shape != (pixels.shape[0], 4, 4):
            raise ValueError(
                f"reprojection_hand_eye: T_base_gripper must have shape ({pixels.shape[0]}, 4, 4) "
                f"(one pose per image), got {T_bg.shape}"
            )
        for name, v in (("X0", X0), ("Y0", Y0)):
            if v is not None:
                _checks.check_poses(name, v)
    if (X0 is None) != (Y0 is None):
        raise ValueError("reprojection_hand_eye: give both X0 and Y0 or neither")
    if X0 is None:
        X0, Y0 = _start(T_bg, pixels, mask, points, camera, setup, eager)
    Ginv = T_bg if setup == "eye_to_hand" else se3.inverse(T_bg)
    base = camera.params.astype(pixels.dtype)
    maskf = mask.astype(pixels.dtype)
    x0 = {"X": Pose(jnp.asarray(X0, pixels.dtype)), "Y": Pose(jnp.asarray(Y0, pixels.dtype))}
    free = scale = None
    if refine_intrinsics:
        free_np = np.array([i for i, n in enumerate(PARAM_NAMES) if n not in fixed], dtype=np.int32)
        f0 = 1000.0  # pixel-valued parameters scaled to O(1) for LM's isotropic damping
        scale = jnp.asarray(np.array([f0] * 4 + [1.0] * 5)[free_np], pixels.dtype)
        free = jnp.asarray(free_np)
        x0["intrinsics"] = base[free] / scale
    args = (Ginv, pixels, maskf, points, base, free, scale)
    if robust is not None and robust_threshold is None and eager:
        r0 = np.linalg.norm(np.asarray(_residual(x0, args)), axis=-1)[np.asarray(mask).ravel()]
        k = {"huber": 1.345, "cauchy": 2.385}.get(robust, 1.345)
        robust_threshold = k * 1.4826 * float(np.median(r0)) / np.sqrt(2.0)  # per coordinate
    sol = least_squares(
        _residual,
        x0,
        args,
        robust=robust,
        robust_threshold=robust_threshold,
        max_steps=max_steps,
        recentre=0,
        unit=unit,
    )
    refine = bool(refine_intrinsics)
    return _finish(
        sol, base, free, scale, mask, setup, refine, tuple(fixed) if refine else (), camera
    )


def _finish(sol, base, free, scale, mask, setup, refine, fixed, camera):
    fix, per, rms = masked_stats(sol, mask)
    cov = sol.covariance * fix
    if refine:
        params = base.at[free].set(sol.x["intrinsics"] * scale)
        camera = Camera.from_params(params)
        S = jnp.concatenate([jnp.ones(12, cov.dtype), scale])
        cov = cov * jnp.outer(S, S)
        # The free parameters' indices from the static `fixed` (not the traced `free`: under jit).
        free_np = [i for i, n in enumerate(PARAM_NAMES) if n not in fixed]
        idx = np.concatenate([np.arange(12), 12 + np.asarray(free_np, int)])
        cov = jnp.zeros((21, 21), cov.dtype).at[np.ix_(idx, idx)].set(cov)
    return ReprojectionHandEyeResult(
        X=sol.x["X"],
        Y=sol.x["Y"],
        camera=camera,
        rms_px=rms,
        per_image_rms_px=per,
        num_corners=jnp.sum(mask, -1),
        setup=setup,
        refine_intrinsics=refine,
        fixed=fixed,
        unit=sol.unit,
        **Statistics.of(
            sol,
            covariance=cov,
            std=jnp.sqrt(jnp.diagonal(cov)),
            noise_variance=sol.noise_variance * fix,
        )._asdict(),
    )


def reprojection_robot_world(
    T_base_gripper, pixels, mask, points, camera, **kwargs
) -> ReprojectionHandEyeResult:
    """The robot-world form ``T_base_gripper_i X = Y T_world_cam_i`` from pixels, the world being
    the target: the same maximum-likelihood problem as :func:`reprojection_hand_eye` (``Y`` =
    ``T_base_world``, eye-in-hand), returned unchanged."""
    return reprojection_hand_eye(T_base_gripper, pixels, mask, points, camera, **kwargs)
