"""Camera intrinsics from target observations (Zhang's method, then maximum likelihood on the
driver)."""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .. import _checks
from ..lie import _se3 as se3
from ..solve import least_squares
from ..solve._result import Result, Statistics
from ._camera import PARAM_NAMES, Camera, project_params
from ._pnp import homographies, solve_pnp

__all__ = ["CameraCalibration", "calibrate_camera", "check_observations"]


class CameraCalibration(Result):
    """Result of :func:`calibrate_camera`.

    Attributes:
        camera: the calibrated :class:`Camera`.
        T_cam_target: ``(N, 4, 4)`` target pose in every image.
        covariance: ``(9, 9)`` covariance of ``camera.params`` (:data:`PARAM_NAMES` order: px for
            ``fx fy cx cy``, unitless distortion), the poses marginalised; fixed parameters have
            zero rows. Scaled by the estimated pixel noise ``s^2`` (``noise_variance``).
        std: ``(9,)`` square roots of its diagonal.
        rms_px: reprojection RMS per corner over all observed corners (OpenCV's definition).
        per_image_rms_px: ``(N,)`` the same per image; ``num_corners``: ``(N,)`` corners used.
        noise_variance: ``s^2 = |r|^2 / (2 n_corners - p)`` per pixel coordinate.
        rank, condition: of the information of the whole solve (free intrinsics and the ``N``
            poses); num_steps, status_code: of the solve (:class:`jaxcal.solve.Result`).
        fixed: names of the parameters held at their start.
    """

    camera: Camera
    T_cam_target: Float[Array, "N 4 4"]
    rms_px: Float[Array, ""]
    per_image_rms_px: Float[Array, " N"]
    num_corners: Int[Array, " N"]
    fixed: tuple[str, ...] = eqx.field(static=True, default=())

    def title(self) -> str:
        return "camera calibration"

    def _summary_lines(self) -> list[str]:
        n_img = len(np.asarray(self.num_corners))
        return [
            f"status: {self.status}   images: {n_img}   corners: "
            f"{int(np.sum(self.num_corners))}   steps: {int(self.num_steps)}",
            f"reprojection rms: {float(self.rms_px):.4f} px",
            *param_lines(self.camera.params, self.std, self.fixed),
            self.rank_line(9 - len(self.fixed) + 6 * n_img),
        ]


def param_lines(params, std, fixed=()) -> list[str]:
    """``  fx:  value ± 1-sigma`` per camera parameter, ``(fixed)`` after the held ones."""
    return [
        f"  {name:>2}: {v: .8g} ± {e:.3g}" + ("  (fixed)" if name in fixed else "")
        for name, v, e in zip(PARAM_NAMES, np.asarray(params), np.asarray(std), strict=True)
    ]


def check_observations(fn: str, pixels, mask, points, min_per_image: int = 0):
    """Shapes and finiteness of ``(pixels (N, P, 2), mask (N, P), points (P, 3))`` at the boundary;
    returns them as float/bool arrays with masked pixels zeroed."""
    traced = _checks.is_traced(pixels, mask, points)
    pixels = jnp.asarray(pixels)
    if not jnp.issubdtype(pixels.dtype, jnp.floating):
        pixels = pixels.astype(jnp.result_type(float))
    points = jnp.asarray(points, pixels.dtype)
    if pixels.ndim < 3 or pixels.shape[-1] != 2:
        raise ValueError(f"{fn}: pixels must have shape (N, P, 2), got {pixels.shape}")
    if points.ndim != 2 or points.shape[-1] != 3 or points.shape[0] != pixels.shape[-2]:
        raise ValueError(
            f"{fn}: points must have shape (P, 3) with P = {pixels.shape[-2]}, got {points.shape}"
        )
    mask = jnp.ones(pixels.shape[:-1], bool) if mask is None else jnp.asarray(mask)
    if mask.shape != pixels.shape[:-1]:
        raise ValueError(f"{fn}: mask must have shape {pixels.shape[:-1]}, got {mask.shape}")
    if mask.dtype != bool:
        raise TypeError(f"{fn}: mask must be boolean, got {mask.dtype}")
    if not traced:
        m = np.asarray(mask)
        px = np.asarray(pixels)
        bad = m & ~np.all(np.isfinite(px), -1)
        if bad.any():
            raise ValueError(
                f"{fn}: pixels contain NaN or infinity where mask is True "
                f"(first at {tuple(int(i) for i in np.argwhere(bad)[0])})"
            )
        _checks.check_finite(f"{fn}: points", points)
        counts = m.reshape(-1, m.shape[-1]).sum(-1)
        if min_per_image and (counts < min_per_image).any():
            i = int(np.argmax(counts < min_per_image))
            raise ValueError(
                f"{fn}: image {i} has {int(counts[i])} observed corners, needs at least "
                f"{min_per_image} (drop it or mask it out)"
            )
    pixels = jnp.where(mask[..., None], pixels, 0.0)
    return pixels, mask, points


def _init_focal(pixels, mask, points, c):
    """``fx, fy`` from the homographies with the principal point ``c`` known (Zhang 2000, sec. 3.1,
    with the two orthogonality constraints linear in ``1/fx^2``, ``1/fy^2``)."""
    Hs = homographies(points[:, :2], pixels - c, mask)
    Hs = np.asarray(Hs)
    rows, rhs = [], []
    for H in Hs:
        h1, h2 = H[:, 0], H[:, 1]
        rows.append([h1[0] * h2[0], h1[1] * h2[1]])
        rhs.append(-h1[2] * h2[2])
        rows.append([h1[0] ** 2 - h2[0] ** 2, h1[1] ** 2 - h2[1] ** 2])
        rhs.append(-(h1[2] ** 2 - h2[2] ** 2))
    a = np.linalg.lstsq(np.asarray(rows), np.asarray(rhs), rcond=None)[0]
    return 1.0 / np.sqrt(np.abs(a))


def _residual(x, args):
    base, free, scale, T0, pixels, maskf, points = args
    params = base.at[free].set(x["intrinsics"] * scale)
    T = T0 @ se3.exp(x["poses"])
    p_cam = jnp.einsum("nij,pj->npi", T[:, :3, :3], points) + T[:, None, :3, 3]
    r = (project_params(params, p_cam) - pixels) * maskf[..., None]
    return r.reshape(-1, 2)


def calibrate_camera(
    pixels: Float[Array, "N P 2"],
    mask,
    points: Float[Array, "P 3"],
    image_size: tuple[int, int],
    *,
    camera0: Camera | None = None,
    fixed: Sequence[str] = (),
    robust: str | None = None,
    max_steps: int = 100,
) -> CameraCalibration:
    """Intrinsics and distortion from corners of a planar target seen in ``N >= 2`` images.

    Starts from Zhang's closed form (principal point at the image centre, focal lengths from the
    homographies; or ``camera0``), per-image poses by :func:`solve_pnp`, then minimises the pixel
    reprojection error of every observed corner over the 9 camera parameters and the ``N`` poses
    with :func:`jaxcal.least_squares` (the same objective as ``cv2.calibrateCamera``).

    Args:
        pixels: ``(N, P, 2)`` detected corners (``Observations.pixels``); ``mask``: ``(N, P)`` bool.
        points: ``(P, 3)`` target points (``Target.points``, planar, ``z = 0``).
        image_size: ``(width, height)`` in pixels.
        camera0: start (its values stay for the ``fixed`` parameters).
        fixed: parameter names (:data:`PARAM_NAMES`) held at their start, e.g. ``("k3",)`` or
            ``("p1", "p2", "k3")`` (OpenCV's ``CALIB_FIX_K3``, ``CALIB_ZERO_TANGENT_DIST``).
        robust: ``None``, ``"huber"`` or ``"cauchy"`` per corner.

    Returns:
        :class:`CameraCalibration`.
    """
    pixels, mask, points = check_observations(
        "calibrate_camera", pixels, mask, points, min_per_image=4
    )
    if np.shape(image_size) != (2,) or min(image_size) <= 0:
        raise ValueError(
            f"calibrate_camera: image_size must be (width, height) in pixels, got {image_size!r}"
        )
    bad = [f for f in fixed if f not in PARAM_NAMES]
    if bad:
        raise ValueError(f"calibrate_camera: fixed names {bad} not in {PARAM_NAMES}")
    n_img = pixels.shape[0]
    if n_img < 2 and camera0 is None:
        raise ValueError(
            "calibrate_camera: needs at least 2 images (or camera0 and fixed intrinsics)"
        )
    w, h = (float(v) for v in image_size)
    if camera0 is None:
        c = jnp.array([(w - 1) / 2, (h - 1) / 2], pixels.dtype)
        fx, fy = _init_focal(pixels, mask, points, c)
        camera0 = Camera(jnp.array([[fx, 0, c[0]], [0, fy, c[1]], [0, 0, 1]], pixels.dtype))
    base = camera0.params.astype(pixels.dtype)
    free = np.array([i for i, n in enumerate(PARAM_NAMES) if n not in fixed], dtype=np.int32)
    # Scale pixel-valued parameters to O(1) so LM's isotropic damping suits every direction.
    f0 = max(w, h)
    scale_all = np.array([f0] * 4 + [1.0] * 5)
    scale = jnp.asarray(scale_all[free], pixels.dtype)
    pnp = solve_pnp(pixels, mask, points, camera0, refine=False)
    # The N poses are one (N, 6) array of right increments on the PnP poses: one vectorised exp
    # instead of N pose leaves keeps the compiled solve small (the intrinsics marginal covariance
    # does not depend on how the poses are parametrised).
    T0 = pnp.T_cam_target
    x0 = {"intrinsics": base[free] / scale, "poses": jnp.zeros((n_img, 6), pixels.dtype)}
    maskf = mask.astype(pixels.dtype)
    sol = least_squares(
        _residual,
        x0,
        (base, jnp.asarray(free), scale, T0, pixels, maskf, points),
        robust=robust,
        max_steps=max_steps,
        recentre=0,
    )
    return _finish(sol, base, free, scale, T0, mask, n_img, tuple(fixed))


def masked_stats(sol, mask):
    """``(fix, per_image_rms, rms)`` of a solve whose residuals are ``(N * P, 2)`` with masked
    corners zeroed: ``fix`` rescales the driver's ``s^2 = |r|^2 / (m - p)`` (which counts the zeros)
    to the observed residuals, ``|r|^2 / (2 n_observed - p)``; the RMS are per observed corner
    (OpenCV's)."""
    p = sol.covariance.shape[0]
    n_obs = jnp.sum(mask)
    fix = (2 * mask.size - p) / jnp.maximum(2 * n_obs - p, 1)
    r2 = jnp.sum(sol.residuals.reshape(mask.shape[0], -1, 2) ** 2, -1)
    per = jnp.sqrt(jnp.sum(r2, -1) / jnp.maximum(jnp.sum(mask, -1), 1))
    return fix, per, jnp.sqrt(jnp.sum(r2) / jnp.maximum(n_obs, 1))


def _finish(sol, base, free, scale, T0, mask, n_img, fixed):
    params = base.at[free].set(sol.x["intrinsics"] * scale)
    T = T0 @ se3.exp(sol.x["poses"])
    nf = len(free)
    fix, per, rms = masked_stats(sol, mask)
    cov_free = sol.covariance[:nf, :nf] * fix * jnp.outer(scale, scale)
    cov = jnp.zeros((9, 9), params.dtype).at[np.ix_(free, free)].set(cov_free)
    return CameraCalibration(
        camera=Camera.from_params(params),
        T_cam_target=T,
        rms_px=rms,
        per_image_rms_px=per,
        num_corners=jnp.sum(mask, -1),
        fixed=fixed,
        **Statistics.of(
            sol,
            covariance=cov,
            std=jnp.sqrt(jnp.diag(cov)),
            noise_variance=sol.noise_variance * fix,
        )._asdict(),
    )
