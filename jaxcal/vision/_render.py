"""Rendered images of a target at known poses (for tests that run the real detector)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._camera import Camera, normalize_params
from ._detect import opencv_board, require_cv2
from ._targets import Target

__all__ = ["board_image", "render_images"]


def board_image(target: Target, pixels_per_unit: float, border: float = 1.0):
    """Gray uint8 image of the printed target, ``pixels_per_unit`` image pixels per target length
    unit, with a white ``border`` (in squares) all round; returns ``(image, origin)``: board
    coordinates ``(x, y)`` sit at image column/row ``(x, y) * pixels_per_unit + origin - 0.5``."""
    cv2 = require_cv2()
    s = float(pixels_per_unit)
    sq = int(round(target.square * s))
    s = sq / target.square  # whole pixels per square
    pad = int(round(border * sq))
    if target.kind == "charuco":
        w, h = target.cols * sq, target.rows * sq
        img = opencv_board(target).generateImage((w, h), marginSize=0, borderBits=1)
        origin = np.array([pad, pad], float)
    elif target.kind == "chessboard":
        i, j = np.indices((target.rows * sq, target.cols * sq)) // sq
        img = np.where((i + j) % 2 == 0, 0, 255).astype(np.uint8)
        # inner corner 0 is the first square's far corner: points start at one square in
        origin = np.array([pad + sq, pad + sq], float)
    elif target.kind == "circle_grid":
        pts = np.asarray(target.points)[:, :2]
        w = int(np.ceil((pts[:, 0].max() + 2 * target.square) * s))
        h = int(np.ceil((pts[:, 1].max() + 2 * target.square) * s))
        img = np.full((h, w), 255, np.uint8)
        for x, y in pts:
            cx, cy = (x + target.square) * s, (y + target.square) * s
            cv2.circle(
                img,
                (int(round(cx * 16)), int(round(cy * 16))),
                int(round(0.3 * sq * 16)),
                0,
                -1,
                cv2.LINE_AA,
                shift=4,
            )
        origin = np.array([pad + sq, pad + sq], float)
    else:
        raise ValueError(f"board_image: unknown target kind {target.kind!r}")
    img = np.pad(img, pad, constant_values=255)
    return img, origin + 0.5 * 0, s


@jax.jit
def _maps(params, T, uv):
    # Each pixel's ray (undistorted), intersected with the board plane z = 0 of the target frame.
    xy = normalize_params(params, uv, 30)
    ray = jnp.concatenate([xy, jnp.ones_like(xy[..., :1])], -1)
    R, t = T[:3, :3], T[:3, 3]
    d = ray @ R  # R^T ray
    o = -(R.T @ t)  # camera centre in the target frame
    lam = -o[2] / d[..., 2]
    p = o + lam[..., None] * d
    return p[..., :2], lam > 0


def render_images(
    camera: Camera,
    target: Target,
    T_cam_target,
    image_size: tuple[int, int],
    *,
    key=None,
    blur: float = 0.7,
    noise: float = 2.0,
    supersample: int = 2,
    background: int = 128,
) -> np.ndarray:
    """Gray uint8 images ``(N, height, width)`` of ``target`` seen through ``camera`` (distortion
    included) at the poses ``T_cam_target`` ``(N, 4, 4)``: each pixel's ray meets the board plane
    and samples the printed board (``cv2.remap``), ``supersample`` x ``supersample`` samples
    averaged per pixel, Gaussian blur of ``blur`` px, then Gaussian intensity noise ``noise`` (grey
    levels, from ``key``). Pixel centres are integer coordinates (OpenCV)."""
    cv2 = require_cv2()
    T_all = np.asarray(T_cam_target, np.float64).reshape(-1, 4, 4)
    w, h = (int(v) for v in image_size)
    ss = int(supersample)
    # Board resolution: about twice the finest image sampling at the nearest pose.
    z_min = max(float(np.min(T_all[:, 2, 3])) - target.square * max(target.rows, target.cols), 1e-3)
    ppu = 2.0 * ss * float(np.max(np.asarray(camera.params)[:2])) / z_min
    board, origin, s = board_image(target, ppu)
    board = board.astype(np.float32)
    U, V = np.meshgrid((np.arange(w * ss) + 0.5) / ss - 0.5, (np.arange(h * ss) + 0.5) / ss - 0.5)
    uv = jnp.asarray(np.stack([U, V], -1))
    key = jax.random.PRNGKey(0) if key is None else key
    out = []
    for i, T in enumerate(T_all):
        p, front = (np.asarray(a) for a in _maps(camera.params, jnp.asarray(T), uv))
        mx = (p[..., 0] * s + origin[0] - 0.5).astype(np.float32)
        my = (p[..., 1] * s + origin[1] - 0.5).astype(np.float32)
        mx[~front] = -1e6
        img = cv2.remap(
            board,
            mx,
            my,
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=float(background),
        )
        if ss > 1:
            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        if blur > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur)
        if noise > 0:
            img = img + noise * np.asarray(jax.random.normal(jax.random.fold_in(key, i), img.shape))
        out.append(np.clip(np.round(img), 0, 255).astype(np.uint8))
    return np.stack(out)
