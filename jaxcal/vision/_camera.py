"""Pinhole camera with Brown-Conrady distortion (OpenCV's 5-coefficient model), in JAX."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ..lie import _se3 as se3

__all__ = ["Camera", "PARAM_NAMES"]

#: Order of :attr:`Camera.params` (and of every intrinsics covariance in ``jaxcal.vision``).
PARAM_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


class Camera(eqx.Module):
    """Pinhole intrinsics ``K`` and distortion ``dist = (k1, k2, p1, p2, k3)`` (OpenCV order).

    Pixel coordinates have their origin at the centre of the top-left pixel, ``u`` to the right,
    ``v`` down (OpenCV). The camera frame has ``z`` along the optical axis, ``x`` along ``u``.
    ``K`` has no skew (as ``cv2.calibrateCamera``). Leading batch dimensions on ``K``/``dist`` are
    allowed (a batch of cameras), so a ``Camera`` can be vmapped over.
    """

    K: Float[Array, "... 3 3"]
    dist: Float[Array, "... 5"]

    def __init__(
        self, K: Float[ArrayLike, "... 3 3"], dist: Float[ArrayLike, "... 5"] | None = None
    ):
        K = jnp.asarray(K)
        if not jnp.issubdtype(K.dtype, jnp.floating):
            K = K.astype(jnp.result_type(float))
        if K.shape[-2:] != (3, 3):
            raise ValueError(f"Camera: K must have shape (..., 3, 3), got {K.shape}")
        if dist is None:
            dist = jnp.zeros(K.shape[:-2] + (5,), K.dtype)
        dist = jnp.asarray(dist, K.dtype)
        if dist.shape[-1:] == (4,):
            dist = jnp.concatenate([dist, jnp.zeros(dist.shape[:-1] + (1,), K.dtype)], -1)
        if dist.shape[-1:] != (5,):
            raise ValueError(
                f"Camera: dist must have 4 or 5 coefficients (k1 k2 p1 p2 [k3]), got {dist.shape}"
            )
        if not isinstance(K, jax.core.Tracer) and not isinstance(dist, jax.core.Tracer):
            k = np.asarray(K)
            if not np.all(np.isfinite(k)) or not np.all(np.isfinite(np.asarray(dist))):
                raise ValueError("Camera: K and dist must be finite")
            if (
                np.any(np.abs(k[..., 0, 1]) > 1e-12)
                or np.any(np.abs(k[..., 1, 0]) > 0)
                or np.any(np.abs(k[..., 2, :] - np.array([0.0, 0.0, 1.0])) > 1e-12)
            ):
                raise ValueError(
                    "Camera: K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)"
                )
            if np.any(k[..., 0, 0] <= 0) or np.any(k[..., 1, 1] <= 0):
                raise ValueError("Camera: focal lengths fx, fy must be positive")
        self.K = K
        self.dist = dist

    # --- parameters -------------------------------------------------------------------------
    @property
    def params(self) -> Float[Array, "... 9"]:
        """``[fx, fy, cx, cy, k1, k2, p1, p2, k3]`` (:data:`PARAM_NAMES`)."""
        K = self.K
        return jnp.concatenate(
            [jnp.stack([K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2]], -1), self.dist], -1
        )

    @staticmethod
    def from_params(params: Float[ArrayLike, "... 9"]) -> Camera:
        """Inverse of :attr:`params`."""
        p = jnp.asarray(params)
        return Camera(_k_from(p[..., :4]), p[..., 4:9])

    # --- projection -------------------------------------------------------------------------
    def project_camera_points(self, p_cam: Float[ArrayLike, "... 3"]) -> Float[Array, "... 2"]:
        """Pixels of points given in the camera frame (no check that ``z > 0``)."""
        return project_params(self.params, jnp.asarray(p_cam))

    def project(
        self, T_cam_target: Float[ArrayLike, "... 4 4"], points: Float[ArrayLike, "P 3"]
    ) -> Float[Array, "... P 2"]:
        """Pixels ``(..., P, 2)`` of target ``points`` (target frame, any length unit) seen from the
        pose ``T_cam_target`` (maps target to camera coordinates, same length unit)."""
        return _project_jit(self.params, jnp.asarray(T_cam_target), jnp.asarray(points))

    def jacobian(self, T_cam_target: Float[ArrayLike, "4 4"], points: Float[ArrayLike, "P 3"]):
        """Derivatives of :meth:`project` for one pose: ``(J_pose (P, 2, 6), J_params (P, 2, 9))``,
        the pose by right perturbation ``T @ se3.exp(delta)`` (``delta = [rot, trans]``), the
        intrinsics in :data:`PARAM_NAMES` order. Vmap it for batches."""
        return _jacobian_jit(self.params, jnp.asarray(T_cam_target), jnp.asarray(points))

    def normalize(
        self, pixels: Float[ArrayLike, "... 2"], iterations: int = 20
    ) -> Float[Array, "... 2"]:
        """Undistorted normalised coordinates ``(x/z, y/z)`` of pixels (fixed-point inversion of the
        distortion, as ``cv2.undistortPoints``; exact for ``dist = 0``)."""
        return _normalize_jit(self.params, jnp.asarray(pixels), iterations)

    def __repr__(self) -> str:
        try:
            p = np.asarray(self.params)
        except Exception:  # traced
            return "Camera(<traced>)"
        if p.ndim > 1:
            return f"Camera(batch {p.shape[:-1]})"
        return (
            "Camera(" + ", ".join(f"{n}={v:.6g}" for n, v in zip(PARAM_NAMES, p, strict=True)) + ")"
        )


def _k_from(f4):
    z = jnp.zeros_like(f4[..., 0])
    o = jnp.ones_like(f4[..., 0])
    fx, fy, cx, cy = (f4[..., i] for i in range(4))
    return jnp.stack(
        [jnp.stack([fx, z, cx], -1), jnp.stack([z, fy, cy], -1), jnp.stack([z, z, o], -1)], -2
    )


def distort(dist, xy):
    """Brown-Conrady distortion of normalised coordinates (OpenCV's ``k1 k2 p1 p2 k3`` model)."""
    k1, k2, p1, p2, k3 = (dist[..., i] for i in range(5))
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return jnp.stack([xd, yd], -1)


def project_params(params, p_cam):
    """Pixels of camera-frame points for a parameter vector (:data:`PARAM_NAMES`)."""
    xy = p_cam[..., :2] / p_cam[..., 2:3]
    d = distort(params[..., 4:9], xy)
    return d * params[..., 0:2] + params[..., 2:4]


def normalize_params(params, pixels, iterations: int = 20):
    """Fixed-point undistortion (the iteration ``cv2.undistortPoints`` uses)."""
    xd = (pixels - params[..., 2:4]) / params[..., 0:2]
    dist = params[..., 4:9]

    def body(_, xy):
        k1, k2, p1, p2, k3 = (dist[..., i] for i in range(5))
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return jnp.stack([(xd[..., 0] - dx) / radial, (xd[..., 1] - dy) / radial], -1)

    return jax.lax.fori_loop(0, iterations, body, xd)


@jax.jit
def _project_jit(params, T, p):
    p_cam = jnp.einsum("...ij,pj->...pi", T[..., :3, :3], p) + T[..., None, :3, 3]
    return project_params(params[..., None, :] if params.ndim > 1 else params, p_cam)


@jax.jit
def _jacobian_jit(params, T, p):
    def f(delta, prm):
        Tp = T @ se3.exp(delta)
        return project_params(prm, p @ Tp[:3, :3].T + Tp[:3, 3])

    zero = jnp.zeros(6, T.dtype)
    return jax.jacfwd(f, 0)(zero, params), jax.jacfwd(f, 1)(zero, params)


_normalize_jit = jax.jit(normalize_params, static_argnums=2)
