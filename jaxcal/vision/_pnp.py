"""Planar homographies and per-image target poses (PnP) from masked corners, in JAX (no OpenCV)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .. import _linalg as la
from ..lie import _se3 as se3
from ..solve import Pose, least_squares
from ._camera import Camera, project_params

__all__ = ["homography", "solve_pnp"]


def _normaliser(xy, w):
    # Hartley's conditioning: weighted centroid to the origin, mean distance sqrt(2).
    n = jnp.maximum(jnp.sum(w), 1.0)
    c = jnp.sum(w[:, None] * xy, 0) / n
    d = jnp.sum(w * jnp.linalg.norm(xy - c, axis=-1)) / n
    s = jnp.sqrt(2.0) / jnp.maximum(d, 1e-300)
    return jnp.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]], dtype=xy.dtype)


def homography(
    src: Float[Array, "P 2"], dst: Float[Array, "P 2"], mask: Bool[Array, " P"] | None = None
):
    """``H`` (3x3, ``H[2, 2] = 1``) with ``dst ~ H [src, 1]`` from the corners where ``mask`` is
    True (at least 4, not 3 on a line), by the conditioned direct linear transform (Hartley &
    Zisserman, Multiple View Geometry, Alg. 4.2). Jit/vmap safe; masked corners do not count."""
    src = jnp.asarray(src)
    dst = jnp.asarray(dst, src.dtype)
    w = jnp.ones(src.shape[0], src.dtype) if mask is None else jnp.asarray(mask).astype(src.dtype)
    Ts, Td = _normaliser(src, w), _normaliser(dst, w)
    a = src @ Ts[:2, :2].T + Ts[:2, 2]
    b = dst @ Td[:2, :2].T + Td[:2, 2]
    one, zero = jnp.ones_like(a[:, :1]), jnp.zeros_like(a[:, :1])
    ah = jnp.concatenate([a, one], -1)
    r1 = jnp.concatenate([ah, zero, zero, zero, -b[:, :1] * ah], -1)
    r2 = jnp.concatenate([zero, zero, zero, ah, -b[:, 1:] * ah], -1)
    A = jnp.concatenate([r1 * w[:, None], r2 * w[:, None]], 0)
    _, V = la.eigh_ad(A.T @ A)
    Hn = V[:, 0].reshape(3, 3)
    # inv(Td) in closed form (no LAPACK under vmap): undo the scale and the shift.
    s, c = Td[0, 0], -Td[:2, 2] / Td[0, 0]
    Td_inv = jnp.array(
        [[1.0 / s, 0.0, c[0]], [0.0, 1.0 / s, c[1]], [0.0, 0.0, 1.0]], dtype=src.dtype
    )
    H = Td_inv @ Hn @ Ts
    return H / H[2, 2]


def pose_from_homography(H: Float[Array, "3 3"]) -> Float[Array, "4 4"]:
    """``T_cam_target`` of a plane ``z = 0`` from its homography to normalised image coordinates
    (Zhang 2000, sec. 3.1): ``H ~ [r1 r2 t]``, scale from the mean column norm, ``t_z > 0``,
    rotation the nearest to ``[r1, r2, r1 x r2]``."""
    lam = 2.0 / (jnp.linalg.norm(H[:, 0]) + jnp.linalg.norm(H[:, 1]))
    lam = jnp.where(H[2, 2] * lam < 0, -lam, lam)
    r1, r2, t = lam * H[:, 0], lam * H[:, 1], lam * H[:, 2]
    R = la.nearest_rotation(jnp.stack([r1, r2, jnp.cross(r1, r2)], -1))
    return se3.from_rt(R, t)


def _pnp_residual(x, args):
    params, pixels, mask, points = args
    T = x["T"].T
    p_cam = points @ T[:3, :3].T + T[:3, 3]
    return (project_params(params, p_cam) - pixels) * mask[:, None]


def _pnp_one(params, pixels, mask, points, refine: bool):
    xy = Camera.from_params(params).normalize(pixels)
    T0 = pose_from_homography(homography(points[:, :2], xy, mask))
    maskf = mask.astype(pixels.dtype)
    if not refine:
        return T0, jnp.int32(0)
    sol = least_squares(
        _pnp_residual, {"T": Pose(T0)}, (params, pixels, maskf, points), recentre=0, max_steps=50
    )
    return sol.x["T"], sol.status_code


_pnp_batch = eqx.filter_jit(jax.vmap(_pnp_one, in_axes=(None, 0, 0, None, None)))

#: ``homographies(src (P, 2), dst (N, P, 2), mask (N, P)) -> (N, 3, 3)``, compiled once per shape.
homographies = jax.jit(jax.vmap(homography, in_axes=(None, 0, 0)))


class PnPResult(eqx.Module):
    """Per-image poses from :func:`solve_pnp`: ``T_cam_target`` ``(N, 4, 4)``, ``rms_px`` ``(N,)``
    (per corner, OpenCV's definition), ``num_corners`` ``(N,)`` and ``status_code`` ``(N,)``."""

    T_cam_target: Float[Array, "N 4 4"]
    rms_px: Float[Array, " N"]
    num_corners: Array
    status_code: Array


def solve_pnp(pixels, mask, points, camera: Camera, *, refine: bool = True) -> PnPResult:
    """Pose of a planar target (``points[:, 2] == 0``) in each image: homography start, then the
    reprojection error of the observed corners minimised by :func:`jaxcal.least_squares`.

    Args:
        pixels: ``(N, P, 2)`` detected corners (any value where ``mask`` is False).
        mask: ``(N, P)`` bool, True where corner ``j`` was seen in image ``i`` (>= 4 per image).
        points: ``(P, 3)`` target points (``Target.points``).
        camera: :class:`Camera`.
        refine: minimise the reprojection error (maximum likelihood); ``False`` keeps the
            homography pose of the undistorted corners (exact without noise, cheaper to compile).
    """
    from ._calibrate import check_observations

    # Shapes, NaN where seen and at least 4 corners per image, eagerly (it returned NaN poses with
    # only a status code, or an opaque broadcasting error).
    mask = jnp.asarray(mask, bool)
    pixels, mask, points = check_observations("solve_pnp", pixels, mask, points, min_per_image=4)
    return _solve_pnp(pixels, mask, points, camera, refine)


def _solve_pnp(pixels, mask, points, camera: Camera, refine: bool) -> PnPResult:
    """:func:`solve_pnp` without its checks, for callers that pass images with fewer than 4
    corners (left out by their status code)."""
    pixels = jnp.asarray(pixels)
    if not jnp.issubdtype(pixels.dtype, jnp.floating):
        pixels = pixels.astype(jnp.result_type(float))
    mask = jnp.asarray(mask, bool)
    points = jnp.asarray(points, pixels.dtype)
    pixels = jnp.where(mask[..., None], pixels, 0.0)
    T, code = _pnp_batch(camera.params.astype(pixels.dtype), pixels, mask, points, refine)
    proj = camera.project(T, points)
    err2 = jnp.sum((proj - pixels) ** 2, -1) * mask
    n = jnp.sum(mask, -1)
    rms = jnp.sqrt(jnp.sum(err2, -1) / jnp.maximum(n, 1))
    return PnPResult(T, rms, n, code)
