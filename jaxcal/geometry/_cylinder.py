"""Cylinder: constrained linear quadric fit, then geometric LM in a minimal chart (docs/geometry.md,
'Cylinder')."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import _linalg as la
from ..solve import _status
from ..solve._least_squares import least_squares
from ..solve._result import Result, Statistics, value_line
from . import _common as common


class CylinderFit(Result):
    """Fitted cylinder ``{p : |(I - a a^T)(p - point)| = radius}``.

    Attributes:
        point: ``(3,)`` axis point closest to the centroid of the data.
        axis: ``(3,)`` unit axis direction (sign: largest component positive, or along ``hint``).
        radius: radius (length unit).
        basis: ``(2, 3)`` unit vectors ``e1, e2`` perpendicular to ``axis``.
        covariance: ``(5, 5)`` of ``[a, b, s, t, radius]``: perturbed axis
            ``normalize(axis + a e1 + b e2)`` (rad), axis point ``point + s e1 + t e2``; the
            along-axis position is a gauge and is not a parameter.
        std: ``(5,)``. residual_rms: RMS of the orthogonal distances ``|(I - aa^T)(p - point)| -
        R``. quadric_eigenvalues: ``(3,)`` eigenvalues of the unconstrained quadric's quadratic
        part,
            scaled to sum 2 (a cylinder has ``(0, 1, 1)``): how cylinder-like the raw data are.
        noise_variance, rank, condition, num_steps, status_code, method, unit.
    """

    point: Float[Array, " 3"]
    axis: Float[Array, " 3"]
    radius: Float[Array, ""]
    basis: Float[Array, "2 3"]
    residual_rms: Float[Array, ""]
    quadric_eigenvalues: Float[Array, " 3"]
    method: str = eqx.field(static=True, default="lm")

    def title(self) -> str:
        return f"cylinder fit ({self.method})"

    def _summary_lines(self) -> list[str]:
        s = np.asarray(self.std)
        tilt = common.tilt_std_deg(self.covariance)
        return [
            f"cylinder fit ({self.method}): {self.status}   steps: {int(self.num_steps)}",
            value_line("point", self.point, unit=self.unit),
            value_line("axis", self.axis),
            value_line("radius", self.radius, s[4:], unit=self.unit),
            "1-sigma axis (deg, principal): {:.3g} {:.3g}".format(*tilt)
            + f"   axis position: {s[2]:.3g} {s[3]:.3g}",
            f"residual RMS: {float(self.residual_rms):.4g}   rank: {int(self.rank)} of 5   "
            f"condition: {float(self.condition):.3g}   raw quadric eigenvalues: "
            + " ".join(f"{v:.3f}" for v in np.asarray(self.quadric_eigenvalues)),
        ]


def cylinder_residuals(u, p0, e1, e2, R, delta, points):
    """Orthogonal distances ``(N,)`` to the cylinder in the chart ``delta = [a, b, s, t, dR]``."""
    u2 = common.chart_unit(u, e1, e2, delta[:2])
    q = points - (p0 + delta[2] * e1 + delta[3] * e2)
    perp = q - (q @ u2)[:, None] * u2
    return jnp.sqrt(jnp.sum(perp * perp, -1)) - (R + delta[4])


def _circle_given_axis(points, u):
    """Constrained linear quadric for a fixed axis: with ``Q = I - uu^T`` the quadric is
    ``|P p|^2 + g.p + J = 0``, i.e. a Kasa circle in the plane perpendicular to ``u``: always a real
    cylinder. Returns the axis point nearest the centroid, radius and the geometric RMS."""
    e1, e2 = common.perp_basis(u)
    m = jnp.mean(points, axis=0)
    q = points - m
    xy = jnp.stack([q @ e1, q @ e2], -1)
    A = jnp.concatenate([2 * xy, jnp.ones((xy.shape[0], 1))], -1)
    sol = la.lstsq_ad(A, jnp.sum(xy * xy, -1))
    c = sol[:2]
    # R^2 = k + |c|^2 equals the mean squared distance to c, so it is never negative.
    R = jnp.sqrt(jnp.maximum(sol[2] + c @ c, 0.0))
    p0 = m + c[0] * e1 + c[1] * e2
    d = jnp.linalg.norm(xy - c, axis=-1) - R
    return p0, R, jnp.sqrt(jnp.mean(d * d))


def _smallest_right_singular_vector(D):
    """Right singular vector of the smallest singular value of a tall ``D`` in plain jnp:
    Householder QR (``D = QR``, no squaring), the eigenvector of ``R^T R`` as a start, then inverse
    iteration on ``R^T R`` through two triangular solves (each step divides the error by ``(s_min /
    s_next)^2``). A zero pivot of ``R`` (noise-free data) already makes the start exact."""
    _, _, R = la.householder_qr(D)
    v = la.eigh_ad(R.T @ R)[1][:, 0]
    # Shift by a rounding-level amount so an exactly singular R stays invertible.
    shift = 1e-14 * jnp.max(jnp.abs(R))
    Rs = R + shift * jnp.eye(R.shape[0], dtype=R.dtype)
    for _ in range(3):
        w = la.solve_upper(Rs, la.solve_upper_transpose(Rs, v, 0.0), 0.0)
        w = w / jnp.maximum(jnp.sqrt(jnp.sum(w * w)), 1e-300)
        v = jnp.where(jnp.all(jnp.isfinite(w)), w, v)
    return v


def quadric_cylinder(points):
    """Algebraic start (docs/geometry.md, 'Cylinder'): general quadric by SVD on centred, scaled
    points; candidate axes are the eigenvectors of its quadratic part; each gets the constrained
    (true-cylinder) fit and the one with the smallest geometric RMS wins. Returns ``(p0, u, R,
    eigenvalues)``."""
    m = jnp.mean(points, axis=0)
    sc = jnp.sqrt(jnp.mean(jnp.sum((points - m) ** 2, -1)))
    x, y, z = ((points - m) / sc).T
    D = jnp.stack([x * x, y * y, z * z, x * y, x * z, y * z, x, y, z, jnp.ones_like(x)], -1)
    if D.shape[0] < D.shape[1]:  # 9 points (the fewest that fix a quadric): zero rows keep D^T D
        D = jnp.concatenate([D, jnp.zeros((D.shape[1] - D.shape[0], D.shape[1]), D.dtype)])
    v = _smallest_right_singular_vector(D)
    Q = jnp.array(
        [[v[0], v[3] / 2, v[4] / 2], [v[3] / 2, v[1], v[5] / 2], [v[4] / 2, v[5] / 2, v[2]]]
    )
    tr = jnp.trace(Q)
    Q = Q * 2.0 / jnp.where(jnp.abs(tr) > 1e-300, tr, 1.0)
    lam, V = la.eigh_ad(Q)
    fits = [_circle_given_axis(points, V[:, k]) for k in range(3)]
    rms = jnp.stack([f[2] for f in fits])
    k = jnp.argmin(jnp.where(jnp.isfinite(rms), rms, jnp.inf))
    p0 = jnp.stack([f[0] for f in fits])[k]
    R = jnp.stack([f[1] for f in fits])[k]
    u = V[:, k]
    order = jnp.argsort(jnp.abs(lam))
    return p0, u, R, lam[order]


def _orient(u, hint):
    ref = u * jnp.sign(u[jnp.argmax(jnp.abs(u))]) if hint is None else hint
    return jnp.where(jnp.dot(u, ref) < 0, -u, u)


def _recentre(p0, u, points):
    m = jnp.mean(points, axis=0)
    return p0 + jnp.dot(m - p0, u) * u


def _core(points, hint, sigma, method, max_steps):
    p0, u, R, lam = quadric_cylinder(points)
    u = _orient(u, hint)
    p0 = _recentre(p0, u, points)
    steps, code_fit = jnp.array(0), jnp.array(_status.OK, jnp.int32)
    if method == "lm":
        base = jax.lax.stop_gradient((u, p0, *common.perp_basis(u), R))
        w = 1.0 if sigma is None else 1.0 / sigma

        def residual(delta, data):
            b, P = data
            return w * cylinder_residuals(*b, delta, P)

        sol = least_squares(
            residual,
            jnp.zeros(5),
            (base, points),
            method="lm",
            recentre=0,
            noise="estimate" if sigma is None else "known",
            max_steps=max_steps,
        )
        d = sol.x
        u = _orient(common.chart_unit(base[0], base[2], base[3], d[:2]), hint)
        p0 = _recentre(base[1] + d[2] * base[2] + d[3] * base[3], u, points)
        R = base[4] + d[4]
        steps, code_fit = sol.num_steps, sol.status_code
    # Covariance in the chart centred at the estimate (exact tangent there).
    e1, e2 = common.perp_basis(jax.lax.stop_gradient(u))

    def fn(delta):
        return cylinder_residuals(u, p0, e1, e2, R, delta, points)

    r = fn(jnp.zeros(5))
    s2 = common.noise_variance(r, 5, sigma)
    cov, std, rank, cond, _ = common.gauss_covariance(jax.jacfwd(fn)(jnp.zeros(5)), s2)
    q = points - jnp.mean(points, axis=0)
    ev = la.eigh_ad(q.T @ q)[0]
    degenerate = ev[0] <= 1e-10 * jnp.maximum(ev[2], 1e-300)
    code = common.combine_status(
        common.nonfinite_status(points, r),
        jnp.where(degenerate, _status.DEGENERATE, _status.OK),
        code_fit,
        jnp.where(rank < 5, _status.RANK_DEFICIENT, _status.OK),
    )
    values = dict(
        point=p0,
        axis=u,
        radius=R,
        basis=jnp.stack([e1, e2]),
        residual_rms=jnp.sqrt(jnp.mean(r * r)),
        quadric_eigenvalues=lam,
    )
    return values, Statistics(cov, std, rank, cond, s2, steps, code)


_core_jit = jax.jit(_core, static_argnums=(3, 4))


def fit_cylinder(
    points: Float[Array, "... N 3"],
    method: str = "lm",
    *,
    hint=None,
    sigma: float | None = None,
    max_steps: int = 64,
    unit: str = "",
) -> CylinderFit:
    """Cylinder through ``points`` (``(..., N, 3)``, ``N >= 9``).

    ``"quadric"``: the linear general-quadric fit (on centred, scaled points) gives candidate axes;
    for each, the quadric constrained to a true cylinder (quadratic part ``I - uu^T``) is again
    linear, and the candidate with the smallest orthogonal RMS is returned, so the result is always
    a real cylinder (never a cone, ellipse or complex radius), though biased on partial arcs.
    ``"lm"`` (default): geometric refinement of the orthogonal distances by the foundation LM in a
    minimal 5-parameter chart (axis on the sphere's tangent, axis point perpendicular to the axis,
    radius); unbiased to first order and at the Cramér-Rao bound, also on partial arcs.
    Covariance ``s^2 (J^T J)^-1`` in that chart for both methods (see :class:`CylinderFit`); for
    ``"quadric"`` it describes the noise only, not the algebraic bias (on a 60-degree arc with 0.05
    mm noise the quadric's axis-tilt errors were about 6x its reported 1-sigma, the LM's
    0.95-1.06x).

    Raises:
        ValueError: eagerly, for bad shapes, NaN/inf, fewer than 9 points, or coplanar points.
    """
    if method not in ("lm", "quadric"):
        raise ValueError(f"fit_cylinder: method must be 'lm' or 'quadric', got {method!r}")
    common.check_sigma("fit_cylinder", sigma)
    common.check_direction("fit_cylinder", "hint", hint)
    eager = common.check_points("fit_cylinder points", points, 9)
    if eager:
        lam = common.scatter_eigenvalues(points)
        bad = lam[..., 0] <= 1e-10 * np.maximum(lam[..., 2], 1e-300)
        if np.any(bad):
            raise ValueError(
                "fit_cylinder: points are coplanar: no cylinder is determined"
                + common.first_bad(bad)
            )
    P = jnp.asarray(points, jnp.float64)
    hint = None if hint is None else jnp.asarray(hint, jnp.float64)
    values, stats = common.batched(
        lambda a: _core_jit(a, hint, sigma, method, max_steps), (P,), (2,)
    )
    res = CylinderFit(**values, **stats._asdict(), method=method, unit=unit)
    return common.raise_if_bad(
        res,
        "fit_cylinder",
        {
            _status.DEGENERATE: "points are coplanar: no cylinder is determined",
        },
        eager,
    )
