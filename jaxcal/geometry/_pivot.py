"""Pivot calibration of a tool tip (docs/geometry.md, 'Pivot calibration'): linear least squares,
then LM with covariance."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import _checks, _linalg as la
from ..solve import _status
from ..solve._least_squares import least_squares
from ..solve._result import Result, Statistics, value_line
from . import _common as common


class PivotFit(Result):
    """Tool tip and pivot point from poses pivoting about a fixed point.

    Attributes:
        tip: ``(3,)`` the tip in the tool's (marker's) frame.
        pivot: ``(3,)`` the pivot point in the tracker's (camera's) frame.
        covariance: ``(6, 6)`` of ``[tip, pivot]`` (length unit squared).
        std: ``(6,)``. residual_rms: RMS of ``|R_i tip + t_i - pivot|``.
        sigma_min: smallest singular value of the stacked ``[R_i, -I]`` (near 0: rotations about one
            axis only). noise_variance, rank, condition, num_steps, status_code, unit.
        input_correction: largest Frobenius change made to an input pose when snapping it onto
            SE(3) (rounded or float32 poses; 0 for exact rotations).
    """

    tip: Float[Array, " 3"]
    pivot: Float[Array, " 3"]
    residual_rms: Float[Array, ""]
    sigma_min: Float[Array, ""]
    input_correction: float = eqx.field(static=True, default=0.0)

    def title(self) -> str:
        return "pivot calibration"

    def _summary_lines(self) -> list[str]:
        s = np.asarray(self.std)
        return [
            f"pivot calibration: {self.status}   steps: {int(self.num_steps)}",
            value_line("tip (tool frame)", self.tip, s[:3], unit=self.unit),
            value_line("pivot (tracker frame)", self.pivot, s[3:], unit=self.unit),
            f"residual RMS: {float(self.residual_rms):.4g}   sigma_min: {float(self.sigma_min):.4g}"
            f"   rank: {int(self.rank)} of 6",
            f"input poses snapped to SE(3): largest correction "
            f"{self.input_correction:.2g} (Frobenius)",
        ]


def _core(T, sigma):
    R, t = T[:, :3, :3], T[:, :3, 3]
    n = T.shape[0]
    # Stack [R_i, -I][tip; pivot] = -t_i (3n x 6): normal equations (A^T A = [[nI, -sum R^T],
    # [-sum R, nI]] is well scaled) by the plain-jnp eigen-decomposition (no LAPACK under vmap).
    A = jnp.concatenate([R, -jnp.broadcast_to(jnp.eye(3), (n, 3, 3))], axis=-1).reshape(3 * n, 6)
    N = A.T @ A
    ev = la.eigh_ad(N)[0]
    S = jnp.sqrt(jnp.maximum(ev, 0.0))[::-1]  # singular values of A, descending
    x = la.pinv_solve(N, A.T @ (-t.reshape(-1)))
    x0 = jax.lax.stop_gradient(x)

    def residual(x, data):
        R_, t_ = data
        return (jnp.einsum("nij,j->ni", R_, x["tip"]) + t_ - x["pivot"]) * (
            1.0 if sigma is None else 1.0 / sigma
        )

    sol = least_squares(
        residual,
        {"tip": x0[:3], "pivot": x0[3:]},
        (R, t),
        method="gn",
        noise="estimate" if sigma is None else "known",
        recentre=0,
        max_steps=8,
    )
    r = jnp.einsum("nij,j->ni", R, sol.x["tip"]) + t - sol.x["pivot"]
    degenerate = S[-1] < 1e-6 * S[0]
    code = common.combine_status(
        common.nonfinite_status(T),
        jnp.where(degenerate, _status.DEGENERATE, _status.OK),
        sol.status_code,
    )
    s2 = sol.noise_variance * (1.0 if sigma is None else sigma**2)
    values = dict(
        tip=sol.x["tip"],
        pivot=sol.x["pivot"],
        residual_rms=jnp.sqrt(jnp.mean(jnp.sum(r * r, -1))),
        sigma_min=S[-1],
    )
    return values, Statistics.of(sol, status_code=code, noise_variance=s2)


_core_jit = jax.jit(_core)


def pivot_calibration(
    T_cam_marker: Float[Array, "... N 4 4"], *, sigma: float | None = None, unit: str = ""
) -> PivotFit:
    """Tip offset and pivot point from ``N >= 3`` poses of a tool pivoting about its tip.

    Model: ``R_i tip + t_i = pivot`` for each pose ``T_cam_marker_i = (R_i, t_i)``. Poses within
    1e-3 of rigid (rounded, float32) are snapped onto SE(3) first (``input_correction``). Linear
    least squares on the stacked ``[R_i, -I]`` gives the estimate, a Gauss-Newton pass of the
    foundation driver the covariance ``s^2 (J^T J)^-1`` (``sigma``: known per-coordinate residual
    noise).

    Raises:
        ValueError: eagerly, for bad poses, fewer than 3 poses, or rotations about a single axis
        (the tip's and pivot's components along it trade off).
    """
    common.check_sigma("pivot_calibration", sigma)
    T_cam_marker, correction = _checks.rigid_poses(
        "pivot_calibration T_cam_marker", T_cam_marker, min_count=3
    )
    eager = not _checks.is_traced(T_cam_marker)
    if eager:
        R = T_cam_marker[..., :3, :3]
        # sigma_min of [R_i, -I] vanishes iff all R_i share a fixed axis: that of (R_i - mean R).
        D = (R - R.mean(axis=-3, keepdims=True)).reshape(*R.shape[:-3], -1, 3)
        S = np.linalg.svd(D, compute_uv=False)
        bad = S[..., -1] < 1e-6 * np.maximum(S[..., 0], 1e-300)
        if np.any(bad):
            raise ValueError(
                "pivot_calibration: the poses rotate about a single axis (or not at all): "
                "tilt the tool about at least two different axes" + common.first_bad(bad)
            )
    T = jnp.asarray(T_cam_marker, jnp.float64)
    values, stats = common.batched(lambda a: _core_jit(a, sigma), (T,), (3,))
    res = PivotFit(**values, **stats._asdict(), unit=unit, input_correction=correction)
    return common.raise_if_bad(
        res,
        "pivot_calibration",
        {
            _status.DEGENERATE: (
                "the poses rotate about a single axis (or not at all): tilt the tool about "
                "at least two different axes"
            ),
        },
        eager,
    )
