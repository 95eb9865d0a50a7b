"""Sphere: algebraic (Kasa) fit, then geometric LM (docs/geometry.md, 'Sphere')."""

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


class SphereFit(Result):
    """Fitted sphere: ``center`` (3,), ``radius``, ``covariance`` (4, 4) of ``[center, radius]``,
    ``std`` (4,), ``residual_rms`` (RMS of ``|p - center| - radius``), method, and the statistics of
    :class:`jaxcal.solve.Result`."""

    center: Float[Array, " 3"]
    radius: Float[Array, ""]
    residual_rms: Float[Array, ""]
    method: str = eqx.field(static=True, default="lm")

    def title(self) -> str:
        return f"sphere fit ({self.method})"

    def _summary_lines(self) -> list[str]:
        s = np.asarray(self.std)
        return [
            f"sphere fit ({self.method}): {self.status}   steps: {int(self.num_steps)}",
            value_line("center", self.center, s[:3], unit=self.unit),
            value_line("radius", self.radius, s[3:], unit=self.unit),
            f"residual RMS: {float(self.residual_rms):.4g}   " + self.rank_line(),
        ]


def kasa(points):
    """Algebraic sphere ``|p|^2 = 2 p.c + k`` on centred points (biased on small caps)."""
    m = jnp.mean(points, axis=0)
    q = points - m
    A = jnp.concatenate([2 * q, jnp.ones((q.shape[0], 1))], axis=-1)
    sol = la.lstsq_ad(A, jnp.sum(q * q, -1))
    c = sol[:3]
    return c + m, jnp.sqrt(jnp.maximum(sol[3] + c @ c, 0.0))


def _residual(x, points):
    return jnp.linalg.norm(points - x["center"], axis=-1) - x["radius"]


def _core(points, sigma, method):
    c0, R0 = kasa(points)
    q = points - jnp.mean(points, axis=0)
    lam = la.eigh_ad(q.T @ q)[0]
    degenerate = lam[0] <= 1e-10 * jnp.maximum(lam[2], 1e-300)
    w = 1.0 if sigma is None else 1.0 / sigma

    def fn(x, P):
        return w * _residual(x, P)

    x0 = {"center": jax.lax.stop_gradient(c0), "radius": jax.lax.stop_gradient(R0)}
    if method == "lm":
        sol = least_squares(
            fn, x0, points, method="lm", recentre=0, noise="estimate" if sigma is None else "known"
        )
        c, R = sol.x["center"], sol.x["radius"]
        cov, std, rank, cond, steps, code_fit = (
            sol.covariance,
            sol.std,
            sol.rank,
            sol.condition,
            sol.num_steps,
            sol.status_code,
        )
    else:
        c, R = c0, R0

        def flat(d):
            return fn({"center": c + d[:3], "radius": R + d[3]}, points)

        r0 = flat(jnp.zeros(4))
        s2 = 1.0 if sigma is not None else common.noise_variance(r0, 4, None)
        cov, std, rank, cond, _ = common.gauss_covariance(jax.jacfwd(flat)(jnp.zeros(4)), s2)
        steps, code_fit = jnp.array(0), jnp.array(_status.OK)
    r = _residual({"center": c, "radius": R}, points)
    s2 = common.noise_variance(r, 4, sigma)
    code = common.combine_status(
        common.nonfinite_status(points),
        jnp.where(degenerate, _status.DEGENERATE, _status.OK),
        code_fit,
    )
    return (
        dict(center=c, radius=R, residual_rms=jnp.sqrt(jnp.mean(r * r))),
        Statistics(cov, std, rank, cond, s2, steps, code),
    )


_core_jit = jax.jit(_core, static_argnums=(2,))


def fit_sphere(
    points: Float[Array, "... N 3"],
    method: str = "lm",
    *,
    sigma: float | None = None,
    unit: str = "",
) -> SphereFit:
    """Sphere through ``points`` (``(..., N, 3)``, ``N >= 4``, not coplanar).

    ``"kasa"`` is the linear algebraic fit (biased low on small caps); ``"lm"`` (default) refines it
    by the foundation LM on the geometric distances ``|p_i - c| - R``. Covariance ``s^2 (J^T J)^-1``
    of ``[center, radius]``; on caps smaller than a hemisphere radius and centre are correlated.

    Raises:
        ValueError: eagerly, for bad shapes, NaN/inf, fewer than 4 points, or coplanar points.
    """
    if method not in ("lm", "kasa"):
        raise ValueError(f"fit_sphere: method must be 'lm' or 'kasa', got {method!r}")
    common.check_sigma("fit_sphere", sigma)
    eager = common.check_points("fit_sphere points", points, 4)
    if eager:
        lam = common.scatter_eigenvalues(points)
        bad = lam[..., 0] <= 1e-10 * np.maximum(lam[..., 2], 1e-300)
        if np.any(bad):
            raise ValueError(
                "fit_sphere: points are coplanar: the sphere's centre is not determined"
                + common.first_bad(bad)
            )
    P = jnp.asarray(points, jnp.float64)
    values, stats = common.batched(lambda a: _core_jit(a, sigma, method), (P,), (2,))
    res = SphereFit(**values, **stats._asdict(), method=method, unit=unit)
    return common.raise_if_bad(
        res,
        "fit_sphere",
        {
            _status.DEGENERATE: "points are coplanar: the sphere's centre is not determined",
        },
        eager,
    )
