"""Plane by orthogonal distance regression (docs/geometry.md, 'Plane')."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import _checks, _linalg as la
from ..solve import _status
from ..solve._result import Result, Statistics, value_line
from . import _common as common


class PlaneFit(Result):
    """A fitted plane ``{x : normal . x = offset}`` with its uncertainty.

    Attributes:
        point: ``(3,)`` point on the plane (the centroid), in the points' frame.
        normal: ``(3,)`` unit normal, oriented along ``hint`` or, by default, towards the frame's
            origin (the side a sensor at the origin sees).
        offset: ``normal . point``.
        basis: ``(2, 3)`` in-plane unit vectors ``e1, e2``.
        covariance: ``(3, 3)`` covariance of ``[a, b, h]``: perturbed normal
            ``normalize(normal + a e1 + b e2)`` (rad, first order), point shifted by ``h`` along the
            normal (length unit).
        residual_rms: RMS point-to-plane distance.
        std, noise_variance, rank, condition, num_steps (0: closed form), status_code, unit: as in
            :class:`jaxcal.solve.Result`.
    """

    point: Float[Array, " 3"]
    normal: Float[Array, " 3"]
    offset: Float[Array, ""]
    basis: Float[Array, "2 3"]
    residual_rms: Float[Array, ""]
    num_points: int = eqx.field(static=True)

    @property
    def normal_covariance(self) -> Array:
        """``(3, 3)`` covariance of the unit normal (rank 2)."""
        return common.chart_covariance(self.basis, self.covariance[..., :2, :2])

    def title(self) -> str:
        return "plane fit"

    def _summary_lines(self) -> list[str]:
        tilt = common.tilt_std_deg(self.covariance)
        return [
            f"plane fit: {self.status}   points: {self.num_points}",
            value_line("point", self.point, unit=self.unit),
            value_line("normal", self.normal),
            "1-sigma normal tilt (deg, principal): {:.3g} {:.3g}".format(*tilt),
            f"1-sigma offset along normal ({self.unit or 'length'}): {float(self.std[2]):.3g}",
            f"residual RMS: {float(self.residual_rms):.4g}   rank: {int(self.rank)} of 3",
        ]


def plane_residuals(n, p, e1, e2, delta, points):
    """Signed distances ``(N,)`` of the points to the plane in the chart ``delta = [a, b, h]``."""
    n2 = common.chart_unit(n, e1, e2, delta[:2])
    return (points - (p + delta[2] * n)) @ n2


def closed_form(points, hint=None):
    """Centroid, unit normal (oriented as :func:`fit_plane`) and ascending scatter eigenvalues: the
    ODR plane without its covariance (cheap to trace where only the estimate is needed)."""
    c = jnp.mean(points, axis=0)
    q = points - c
    lam, V = la.eigh_ad(q.T @ q)
    n = V[:, 0]
    ref = -c if hint is None else jnp.asarray(hint, n.dtype)
    # Fallback orientation when the plane passes through the origin: largest component positive.
    ref = jnp.where(
        jnp.abs(jnp.dot(n, ref)) > 1e-12 * (1 + jnp.linalg.norm(c)),
        ref,
        n * jnp.sign(n[jnp.argmax(jnp.abs(n))]),
    )
    return c, jnp.where(jnp.dot(n, ref) < 0, -n, n), lam


def _core(points, hint, sigma, rank_tol):
    c, n, lam = closed_form(points, hint)
    e1, e2 = common.perp_basis(jax.lax.stop_gradient(n))

    def fn(delta):
        return plane_residuals(n, c, e1, e2, delta, points)

    r = fn(jnp.zeros(3))
    s2 = common.noise_variance(r, 3, sigma)
    cov, std, rank, cond, _ = common.gauss_covariance(jax.jacfwd(fn)(jnp.zeros(3)), s2, rank_tol)
    # Collinear (or coincident) points: the second in-plane spread vanishes next to the first.
    degenerate = lam[1] <= 1e-10 * jnp.maximum(lam[2], 1e-300)
    code = common.combine_status(
        common.nonfinite_status(points, r), jnp.where(degenerate, _status.DEGENERATE, _status.OK)
    )
    values = dict(
        point=c,
        normal=n,
        offset=jnp.dot(n, c),
        basis=jnp.stack([e1, e2]),
        residual_rms=jnp.sqrt(jnp.mean(r * r)),
    )
    return values, Statistics(cov, std, rank, cond, s2, jnp.zeros((), jnp.int32), code)


_core_jit = jax.jit(_core, static_argnums=(3,))


def fit_plane(
    points: Float[Array, "... N 3"],
    *,
    hint=None,
    sigma: float | None = None,
    rank_tol: float = 1e-9,
    unit: str = "",
) -> PlaneFit:
    """Orthogonal-distance plane through ``points`` (centroid and least-scatter eigenvector).

    Exact ODR for isotropic Gaussian noise; covariance ``s^2 (J^T J)^-1`` of the point-to-plane
    distances in a minimal 3-parameter chart (:class:`PlaneFit`). Differentiable w.r.t. ``points``.

    Args:
        points: ``(..., N, 3)``, ``N >= 3``, not collinear; leading dimensions are a batch.
        hint: optional ``(3,)`` direction the normal should point along.
        sigma: known noise of the distances (length unit); estimated by default.

    Raises:
        ValueError: eagerly, for bad shapes, NaN/inf, fewer than 3 points, or collinear points.
    """
    common.check_sigma("fit_plane", sigma)
    common.check_direction("fit_plane", "hint", hint)
    _checks.check_rank_tol("fit_plane: rank_tol", rank_tol)
    eager = common.check_points("fit_plane points", points, 3)
    if eager:
        lam = common.scatter_eigenvalues(points)
        bad = lam[..., 1] <= 1e-10 * np.maximum(lam[..., 2], 1e-300)
        if np.any(bad):
            raise ValueError(
                "fit_plane: points are collinear (or coincident): a plane is not determined"
                + common.first_bad(bad)
            )
    P = jnp.asarray(points, dtype=jnp.float64)
    hint = None if hint is None else jnp.asarray(hint, dtype=jnp.float64)
    values, stats = common.batched(lambda x: _core_jit(x, hint, sigma, rank_tol), (P,), (2,))
    res = PlaneFit(**values, **stats._asdict(), num_points=int(P.shape[-2]), unit=unit)
    return common.raise_if_bad(
        res,
        "fit_plane",
        {_status.DEGENERATE: "points are collinear (or coincident): a plane is not determined"},
        eager,
    )
