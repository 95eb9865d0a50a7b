"""Simulated observations with ground truth: projected corners (cheap) and hand-eye cells."""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..lie import _se3 as se3
from ..sim._handeye import hand_eye_problem
from ._camera import Camera, project_params
from ._targets import Target, charuco

__all__ = ["simulate_corners", "VisionHandEyeProblem", "hand_eye_cell", "default_camera"]


def default_camera() -> Camera:
    """A 1600x1200 camera like the shipped real set's, with moderate distortion."""
    K = jnp.array([[1350.0, 0.0, 790.0], [0.0, 1355.0, 625.0], [0.0, 0.0, 1.0]])
    return Camera(K, jnp.array([-0.12, 0.25, 0.001, -0.0015, -0.1]))


def simulate_corners(
    key,
    camera: Camera,
    points,
    T_cam_target,
    noise_px: float = 0.0,
    image_size: tuple[int, int] | None = None,
):
    """Projected target points with i.i.d. Gaussian pixel noise (``noise_px`` per coordinate).

    Returns ``(pixels (..., P, 2), mask (..., P))``: ``mask`` is False for points behind the camera
    and, with ``image_size = (width, height)``, outside the image; their pixels are zero.
    """
    return _simulate_jit(
        key,
        camera.params,
        jnp.asarray(T_cam_target),
        jnp.asarray(points),
        noise_px,
        None if image_size is None else tuple(int(v) for v in image_size),
    )


@partial(jax.jit, static_argnums=5)
def _simulate_jit(key, params, T, points, noise_px, image_size):
    points = points.astype(T.dtype)
    p_cam = jnp.einsum("...ij,pj->...pi", T[..., :3, :3], points) + T[..., None, :3, 3]
    px = project_params(params, p_cam)
    px = px + noise_px * jax.random.normal(key, px.shape, px.dtype)
    mask = p_cam[..., 2] > 0
    if image_size is not None:
        w, h = image_size
        inside = (
            (px[..., 0] >= 0) & (px[..., 0] <= w - 1) & (px[..., 1] >= 0) & (px[..., 1] <= h - 1)
        )
        mask = mask & inside
    return jnp.where(mask[..., None], px, 0.0), mask


class VisionHandEyeProblem(NamedTuple):
    """A simulated hand-eye cell (leading batch dimensions where ``shape`` was given).

    ``G_i X C_i = Y`` with ``G = T_base_gripper`` (eye-in-hand: ``X = T_gripper_cam``,
    ``Y = T_base_target``) or ``inv(T_base_gripper)`` (eye-to-hand: ``X = T_base_cam``,
    ``Y = T_gripper_target``); ``C = T_cam_target`` (true). ``pixels``/``mask`` are the noisy
    detected corners of ``points``. Lengths in metres.
    """

    T_base_gripper: jax.Array
    pixels: jax.Array
    mask: jax.Array
    X: jax.Array
    Y: jax.Array
    T_cam_target: jax.Array


def hand_eye_cell(
    key,
    n_stations: int = 20,
    *,
    camera: Camera | None = None,
    target: Target | None = None,
    setup: str = "eye_in_hand",
    noise_px: float = 0.0,
    shape: tuple[int, ...] = (),
    image_size: tuple[int, int] = (1600, 1200),
    max_angle: float = 0.6,
    target_distance: float = 0.5,
) -> VisionHandEyeProblem:
    """Random hand-eye cell(s) observed through ``camera`` (default :func:`default_camera`) looking
    at ``target`` (default the 7x5 ChArUco board of the shipped data): stations from
    :func:`jaxcal.sim.hand_eye_problem` with the board centred on its target origin, corners
    projected with ``noise_px`` Gaussian noise and masked outside the image."""
    camera = default_camera() if camera is None else camera
    target = charuco(7, 5, 0.036195, 0.018256) if target is None else target
    if setup not in ("eye_in_hand", "eye_to_hand"):
        raise ValueError(
            f"hand_eye_cell: setup must be 'eye_in_hand' or 'eye_to_hand', got {setup!r}"
        )
    return _cell_jit(
        key,
        camera.params,
        jnp.asarray(target.points),
        noise_px,
        int(n_stations),
        setup,
        tuple(int(s) for s in shape),
        tuple(int(v) for v in image_size),
        float(max_angle),
        float(target_distance),
    )


@partial(jax.jit, static_argnums=(4, 5, 6, 7))
def _cell_jit(
    key, params, pts, noise_px, n_stations, setup, shape, image_size, max_angle, target_distance
):
    centre = 0.5 * (jnp.min(pts, 0) + jnp.max(pts, 0))
    shift = _board_frame(centre)
    k_pose, k_noise = jax.random.split(key)
    n = int(np.prod(shape)) if shape else 1
    one = partial(
        hand_eye_problem,
        n_poses=n_stations,
        setup=setup,
        max_angle=max_angle,
        target_distance=target_distance,
    )
    prob = jax.vmap(one)(jax.random.split(k_pose, n)) if shape else one(k_pose)
    if shape:
        prob = jax.tree_util.tree_map(lambda a: a.reshape(shape + a.shape[1:]), prob)
    C = prob.T_cam_target_true @ shift
    Y = prob.Y @ shift
    pixels, mask = _simulate_jit(k_noise, params, C, pts, noise_px, image_size)
    return VisionHandEyeProblem(prob.T_base_gripper_true, pixels, mask, prob.X, Y, C)


def views(key, n: int, target: Target, distance: float = 0.5, max_angle: float = 0.6):
    """``(n, 4, 4)`` ``T_cam_target`` looking at the board centre from ``distance`` with tilts up to
    ``max_angle`` (rad): the camera-calibration counterpart of :func:`hand_eye_cell`."""
    pts = np.asarray(target.points)
    return _views_jit(
        key, int(n), float(distance), float(max_angle), jnp.asarray(0.5 * (pts.min(0) + pts.max(0)))
    )


@partial(jax.jit, static_argnums=1)
def _views_jit(key, n, distance, max_angle, centre):
    prob = hand_eye_problem(key, n, max_angle=max_angle, target_distance=distance)
    return prob.T_cam_target_true @ _board_frame(jnp.asarray(centre))


def _board_frame(centre):
    """``T_old_new`` from the simulator's target frame (``z`` towards the camera) to a printed
    board's (OpenCV: ``z`` into the board, so the camera sees its front) with the board centre on
    the origin."""
    F = jnp.diag(jnp.array([1.0, -1.0, -1.0]))
    return se3.from_rt(F, -F @ centre)
