"""3-D line by orthogonal distance regression (total least squares; docs/geometry.md, 'Line')."""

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


class LineFit(Result):
    """A fitted 3-D line with its uncertainty (arrays may carry leading batch dimensions).

    Attributes:
        point: ``(3,)`` point on the line (the centroid of the points), in the points' frame.
        direction: ``(3,)`` unit direction, oriented first point -> last point (or along ``hint``).
        basis: ``(2, 3)`` unit vectors ``e1, e2`` perpendicular to ``direction``: the chart of the
            covariance.
        covariance: ``(4, 4)`` covariance of ``[a, b, s, t]`` where the perturbed line has direction
            ``normalize(direction + a e1 + b e2)`` (a, b in rad to first order) through
            ``point + s e1 + t e2`` (length unit).
        std: ``(4,)`` square roots of its diagonal.
        residual_rms: RMS orthogonal distance of the points to the line.
        noise_variance: ``s^2`` scaling the covariance (per perpendicular coordinate).
        rank, condition: of ``J^T J``; num_points; num_steps (0: closed form); status_code
            (``jaxcal.solve.status``); unit.
    """

    point: Float[Array, " 3"]
    direction: Float[Array, " 3"]
    basis: Float[Array, "2 3"]
    residual_rms: Float[Array, ""]
    num_points: int = eqx.field(static=True)

    @property
    def direction_covariance(self) -> Array:
        """``(3, 3)`` covariance of the unit direction (rank 2, tangent to the sphere)."""
        return common.chart_covariance(self.basis, self.covariance[..., :2, :2])

    @property
    def point_covariance(self) -> Array:
        """``(3, 3)`` covariance of ``point`` perpendicular to the line (rank 2)."""
        return common.chart_covariance(self.basis, self.covariance[..., 2:, 2:])

    def title(self) -> str:
        return "line fit"

    def _summary_lines(self) -> list[str]:
        tilt = common.tilt_std_deg(self.covariance)
        return [
            f"line fit: {self.status}   points: {self.num_points}",
            value_line("point", self.point, unit=self.unit),
            value_line("direction", self.direction),
            "1-sigma direction (deg, principal): {:.3g} {:.3g}".format(*tilt),
            f"1-sigma point perpendicular ({self.unit or 'length'}): "
            f"{float(self.std[2]):.3g} {float(self.std[3]):.3g}",
            f"residual RMS: {float(self.residual_rms):.4g}   rank: {int(self.rank)} of 4",
        ]


def line_residuals(u, p, e1, e2, delta, points):
    """Perpendicular offsets ``(N, 2)`` of the points from the line in the chart ``delta =
    [a,b,s,t]``."""
    u2 = common.chart_unit(u, e1, e2, delta[:2])
    p2 = p + delta[2] * e1 + delta[3] * e2
    f1, f2 = common.perp_pair(u2, e1)
    q = points - p2
    return jnp.stack([q @ f1, q @ f2], axis=-1)


def _orient(d, points, hint):
    ref = points[-1] - points[0] if hint is None else jnp.asarray(hint, d.dtype)
    return jnp.where(jnp.dot(d, ref) < 0, -d, d)


def _core(points, hint, sigma, rank_tol):
    c = jnp.mean(points, axis=0)
    q = points - c
    S = q.T @ q
    lam, V = la.eigh_ad(S)  # ascending: lam[2] is the line's spread
    d = _orient(V[:, 2], points, hint)
    e1, e2 = common.perp_basis(jax.lax.stop_gradient(d))

    def fn(delta):
        return line_residuals(d, c, e1, e2, delta, points).ravel()

    r = fn(jnp.zeros(4))
    s2 = common.noise_variance(r, 4, sigma)
    cov, std, rank, cond, _ = common.gauss_covariance(jax.jacfwd(fn)(jnp.zeros(4)), s2, rank_tol)
    # Degenerate when the spread along the line does not dominate (lam1 ~ lam2) or is zero.
    degenerate = (lam[2] <= 0) | (lam[1] > 0.5 * lam[2])
    code = common.combine_status(
        common.nonfinite_status(points, r), jnp.where(degenerate, _status.DEGENERATE, _status.OK)
    )
    values = dict(
        point=c, direction=d, basis=jnp.stack([e1, e2]), residual_rms=jnp.sqrt(jnp.mean(r * r) * 2)
    )
    return values, Statistics(cov, std, rank, cond, s2, jnp.zeros((), jnp.int32), code)


_core_jit = jax.jit(_core, static_argnums=(3,))


def fit_line(
    points: Float[Array, "... N 3"],
    *,
    hint=None,
    sigma: float | None = None,
    rank_tol: float = 1e-9,
    unit: str = "",
) -> LineFit:
    """Orthogonal-distance (total least squares) 3-D line through ``points``.

    The estimate is the centroid and the principal axis of the scatter (exact ODR for isotropic
    Gaussian noise); the covariance is ``s^2 (J^T J)^-1`` of the perpendicular residuals in a
    minimal 4-parameter chart (see :class:`LineFit`). Differentiable with respect to ``points``.

    Args:
        points: ``(..., N, 3)`` points in one frame, ``N >= 3``; leading dimensions are a batch.
        hint: optional ``(3,)`` direction the result should point along (default first -> last
        point). sigma: known per-coordinate noise (length unit); by default estimated from the
        residuals. unit: length unit for :meth:`LineFit.summary`.

    Raises:
        ValueError: eagerly, for bad shapes, NaN/inf, fewer than 3 points, or points without a
        dominant direction (all coincident, or spread in a plane as much as along a line).
    """
    common.check_sigma("fit_line", sigma)
    common.check_direction("fit_line", "hint", hint)
    _checks.check_rank_tol("fit_line: rank_tol", rank_tol)
    eager = common.check_points("fit_line points", points, 3)
    if eager:
        lam = common.scatter_eigenvalues(points)
        bad = (lam[..., 2] <= 0) | (lam[..., 1] > 0.5 * lam[..., 2])
        if np.any(bad):
            raise ValueError(
                "fit_line: points have no dominant direction (coincident, or as spread "
                "across as along)" + common.first_bad(bad)
            )
    P = jnp.asarray(points, dtype=jnp.float64)
    hint = None if hint is None else jnp.asarray(hint, dtype=jnp.float64)
    values, stats = common.batched(lambda x: _core_jit(x, hint, sigma, rank_tol), (P,), (2,))
    res = LineFit(**values, **stats._asdict(), num_points=int(P.shape[-2]), unit=unit)
    return common.raise_if_bad(
        res,
        "fit_line",
        {
            _status.DEGENERATE: (
                "points have no dominant direction (coincident, or as spread across as along)"
            )
        },
        eager,
    )
