"""Single-point laser on the robot flange (docs/geometry.md, 'Flange laser'): beam origin ``o`` and
unit direction ``u`` in the flange frame, calibrated jointly with the scanned plane or sphere of
unknown pose."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import _checks, _linalg as la
from ..lie import _se3 as se3
from ..solve import _status
from ..solve._least_squares import least_squares
from ..solve._result import Result, Statistics, value_line
from . import _common as common, _plane, _sphere


class LaserFit(Result):
    """Calibrated flange laser ``p_base = T_base_flange @ (origin + d * direction)`` and its target.

    Attributes:
        origin: ``(3,)`` beam origin (the sensor's zero of distance) in the flange frame.
        direction: ``(3,)`` unit beam direction in the flange frame.
        basis: ``(2, 3)`` chart of ``direction``: perturbed ``normalize(direction + a e1 + b e2)``.
        target: ``"plane"`` or ``"sphere"``.
        plane_normal, plane_offset: the plane ``{x : n.x = offset}`` in the base frame (plane
        target); plane_basis: its normal's chart.  sphere_center, sphere_radius: sphere target (base
        frame). covariance: ``(p, p)`` over ``names``: ``origin (3), direction a b (2)``, then
        ``normal a b,
            offset`` (plane) or ``center (3)[, radius]`` (sphere).
        std: ``(p,)``. singular_values: of the whitened Jacobian at the solution (identifiability:
            a near-zero value is a combination the poses cannot separate). rank, condition.
        residual_rms: RMS residual of the readings (length, along the beam; sphere: to first order).
        noise_variance, num_steps, status_code, unit.
        input_correction: largest Frobenius change made to an input pose when snapping it onto
            SE(3) (rounded or float32 poses; 0 for exact rotations).
    """

    origin: Float[Array, " 3"]
    direction: Float[Array, " 3"]
    basis: Float[Array, "2 3"]
    plane_normal: Array | None
    plane_offset: Array | None
    plane_basis: Array | None
    sphere_center: Array | None
    sphere_radius: Array | None
    singular_values: Float[Array, " p"]
    residual_rms: Float[Array, ""]
    target: str = eqx.field(static=True, default="plane")
    names: tuple[str, ...] = eqx.field(static=True, default=())
    input_correction: float = eqx.field(static=True, default=0.0)

    def title(self) -> str:
        return f"flange laser calibration ({self.target} target)"

    def _summary_lines(self) -> list[str]:
        s = np.asarray(self.std)
        out = [
            f"{self.title()}: {self.status}   steps: {int(self.num_steps)}",
            value_line("beam origin (flange)", self.origin, s[:3], unit=self.unit),
            value_line("beam direction (flange)", self.direction),
            f"1-sigma direction (deg, chart a b): {np.degrees(s[3]):.3g} {np.degrees(s[4]):.3g}",
        ]
        if self.target == "plane":
            out.append(value_line("plane normal (base)", self.plane_normal))
            out.append(value_line("plane offset", self.plane_offset, s[7:8], unit=self.unit))
        else:
            out.append(
                value_line("sphere center (base)", self.sphere_center, s[5:8], unit=self.unit)
            )
            out.append(value_line("sphere radius", self.sphere_radius, s[8:9], unit=self.unit))
        sv = np.asarray(self.singular_values)
        out.append(
            f"residual RMS: {float(self.residual_rms):.4g}   rank: {int(self.rank)} of {sv.size}   "
            f"condition: {float(self.condition):.3g}"
        )
        out.append("singular values of J: " + " ".join(f"{v:.3g}" for v in sv))
        out.append(
            f"input poses snapped to SE(3): largest correction {self.input_correction:.2g} "
            "(Frobenius)"
        )
        if int(self.rank) < sv.size:
            out.append(
                "warning: not identifiable: tilt the flange about two axes relative to the target "
                "and vary the stand-off distance"
            )
        return out


def _laser_points(T_base_flange, origin, direction, distances):
    return se3.apply(T_base_flange, origin + distances[..., None] * direction)


def laser_points(T_base_flange, origin, direction, distances):
    """Measured points in the base frame, ``T_base_flange @ (origin + d * direction)``.

    ``T_base_flange`` ``(..., N, 4, 4)`` and ``distances`` ``(..., N)`` (arrays or nested lists),
    ``origin`` and ``direction`` ``(3,)`` in the flange frame.

    Raises:
        ValueError: eagerly, for mismatched shapes or NaN/infinity.
    """
    name = "laser_points"
    _checks.check_trailing_shape(f"{name}: T_base_flange", T_base_flange, (4, 4))
    _checks.check_trailing_shape(f"{name}: origin", origin, (3,))
    _checks.check_trailing_shape(f"{name}: direction", direction, (3,))
    if np.shape(distances) != np.shape(T_base_flange)[:-2]:
        raise ValueError(
            f"{name}: distances: expected shape {np.shape(T_base_flange)[:-2]} (one reading per "
            f"pose), got {np.shape(distances)}"
        )
    for arg, v in (
        ("T_base_flange", T_base_flange),
        ("origin", origin),
        ("direction", direction),
        ("distances", distances),
    ):
        _checks.check_finite(f"{name}: {arg}", v)

    T, o, u, d = (jnp.asarray(a) for a in (T_base_flange, origin, direction, distances))
    return _laser_points(T, o, u, d)


def _per_cosine(r, cos):
    """Plane distance ``r`` as a reading error: over the beam's cosine to the normal (kept off
    zero: a beam parallel to the plane returns no reading)."""
    return r / jnp.where(jnp.abs(cos) < 1e-3, jnp.where(cos < 0, -1e-3, 1e-3), cos)


def _core(T, d, o0, u0, target, radius, sigma, max_steps):
    R, t = T[:, :3, :3], T[:, :3, 3]
    P = _laser_points(T, o0, u0, d)
    eu1, eu2 = common.perp_basis(u0)
    if target == "plane":
        c, n, _ = _plane.closed_form(P)
        h = jnp.dot(n, c)
        # Linear step with the target fixed: rows [m_i^T, d_i m_i^T] [o; u~] = h - n.t_i
        # (docs/geometry.md, 'Flange laser').
        m = jnp.einsum("nji,j->ni", R, n)
        A = jnp.concatenate([m, d[:, None] * m], -1)
        sol_lin = la.lstsq_ad(A, h - t @ n)
        ut = sol_lin[3:]
        ok_lin = jnp.isfinite(sol_lin).all() & (jnp.abs(jnp.sqrt(jnp.sum(ut * ut)) - 1.0) < 0.2)
        o_start = jnp.where(ok_lin, sol_lin[:3], o0)
        u_start = jnp.where(ok_lin, common.normalize(ut), u0)
        c, n, _ = _plane.closed_form(_laser_points(T, o_start, u_start, d), n)
        h = jnp.dot(n, c)
        tb = (n, *common.perp_basis(n), h)
        n_target = 3
    else:
        o_start, u_start = o0, u0
        cs, rs = _sphere.kasa(P)
        tb = (cs, rs if radius is None else jnp.asarray(radius, T.dtype))
        n_target = 4 if radius is None else 3
    ub = (u_start, *common.perp_basis(u_start))
    base = jax.lax.stop_gradient((o_start, ub, tb))
    w = 1.0 if sigma is None else 1.0 / sigma

    def model(delta, b, data):
        (ob, (u_, e1, e2), tgt) = b
        T_, d_ = data
        o = ob + delta[:3]
        u = common.chart_unit(u_, e1, e2, delta[3:5])
        p = _laser_points(T_, o, u, d_)
        if target == "plane":
            # The noise is on the reading, along the beam: a distance error e moves the point by
            # e * beam and its distance to the plane by e * (beam . n). The residual is the
            # reading error (the plane distance over that cosine, exactly), so that `sigma` and
            # the estimated noise are the reading's.
            n_, f1, f2, h_ = tgt
            nn = common.chart_unit(n_, f1, f2, delta[5:7])
            beam = jnp.einsum("nij,j->ni", T_[:, :3, :3], u)
            return _per_cosine(p @ nn - (h_ + delta[7]), beam @ nn), (o, u, nn, h_ + delta[7])
        cc, rr = tgt
        cen = cc + delta[5:8]
        rad = rr + delta[8] if radius is None else rr
        return jnp.linalg.norm(p - cen, axis=-1) - rad, (o, u, cen, rad)

    p_dim = 5 + n_target
    sol = least_squares(
        lambda x, a: w * model(x, a[0], a[1])[0],
        jnp.zeros(p_dim),
        (base, (T, d)),
        recentre=0,
        method="lm",
        noise="estimate" if sigma is None else "known",
        max_steps=max_steps,
    )
    o, u, ta, tbv = model(sol.x, base, (T, d))[1]
    k = jnp.ones_like(d)
    if target == "sphere":
        # Reading noise along the beam reaches the sphere distance times the incidence cosine:
        # weigh each residual by 1/|cos| at this first estimate and solve again (the weights are
        # held as data there, so the cost stays smooth; they keep their gradients).
        p_hat = _laser_points(T, o, u, d)
        nrm = p_hat - ta
        cos = jnp.sum(jnp.einsum("nij,j->ni", R, u) * nrm, -1) / jnp.linalg.norm(nrm, axis=-1)
        k = 1.0 / jnp.maximum(jnp.abs(cos), 0.1)
        b1 = jax.lax.stop_gradient((o, (u, *common.perp_basis(u)), (ta, tbv)))
        sol = least_squares(
            lambda x, a: w * a[2] * model(x, a[0], a[1])[0],
            jnp.zeros(p_dim),
            (b1, (T, d), k),
            recentre=0,
            method="lm",
            noise="estimate" if sigma is None else "known",
            max_steps=max_steps,
        )
        o, u, ta, tbv = model(sol.x, b1, (T, d))[1]
    # Re-centre every chart at the estimate; covariance there.
    if target == "plane":
        tb2 = (ta, *common.perp_basis(jax.lax.stop_gradient(ta)), tbv)
    else:
        tb2 = (ta, tbv)
    b2 = (o, (u, *common.perp_basis(jax.lax.stop_gradient(u))), tb2)

    def fn(delta):
        return w * k * model(delta, b2, (T, d))[0]

    r = fn(jnp.zeros(p_dim))
    s2 = jnp.asarray(1.0) if sigma is not None else common.noise_variance(r, p_dim, None)
    J = jax.jacfwd(fn)(jnp.zeros(p_dim))
    cov, std, rank, cond, _ = common.gauss_covariance(J, s2)
    # Singular values from the plain-jnp eigen-decomposition of J^T J (descending, like svd); values
    # below about 1e-8 of the largest are at rounding level.
    sv = jnp.sqrt(jnp.maximum(la.eigh_ad(J.T @ J)[0], 0.0))[::-1]
    code = common.combine_status(
        common.nonfinite_status(T, d, r),
        sol.status_code,
        jnp.where(rank < p_dim, _status.RANK_DEFICIENT, _status.OK),
    )
    rms = jnp.sqrt(jnp.mean(r * r)) / w
    noise = s2 * (1.0 if sigma is None else sigma**2)
    values = dict(
        origin=o,
        direction=u,
        basis=jnp.stack(b2[1][1:]),
        plane_normal=None,
        plane_offset=None,
        plane_basis=None,
        sphere_center=None,
        sphere_radius=None,
        singular_values=sv,
        residual_rms=rms,
    )
    if target == "plane":
        values.update(
            plane_normal=ta,
            plane_offset=tbv,
            plane_basis=jnp.stack(common.perp_basis(jax.lax.stop_gradient(ta))),
        )
    else:
        values.update(sphere_center=ta, sphere_radius=tbv)
    return values, Statistics(cov, std, rank, cond, noise, sol.num_steps, code)


_core_jit = jax.jit(_core, static_argnums=(4, 7))


def calibrate_laser(
    T_base_flange: Float[Array, "... N 4 4"],
    distances: Float[Array, "... N"],
    target: str = "plane",
    *,
    origin0=(0.0, 0.0, 0.0),
    direction0=(0.0, 0.0, 1.0),
    radius: float | None = None,
    sigma: float | None = None,
    max_steps: int = 64,
    unit: str = "",
) -> LaserFit:
    """Calibrate a single-point laser on the flange from poses and distance readings of one target.

    Model (docs/geometry.md, 'Flange laser'): ``p_i = T_base_flange_i @ (o + d_i u)`` lies on the
    target: a plane ``n.p = h`` or a sphere ``|p - c| = rho`` (``radius`` fixes ``rho`` for a
    calibrated ball), both of unknown pose. Start: nominal ``origin0``/``direction0`` (CAD) ->
    target fit to the nominal points -> (plane) linear solve for ``(o, u)``; then a joint LM over
    the 5 sensor parameters (``u`` on its sphere chart) and the 3 or 4 target parameters, with
    covariance and the Jacobian's singular values.

    Args:
        T_base_flange: ``(..., N, 4, 4)`` flange poses from the robot, ``N >= 9``; poses within 1e-3
            of rigid (rounded, float32) are snapped onto SE(3) first (``input_correction``).
        distances: ``(..., N)`` laser readings (same length unit as the poses).
        target: ``"plane"`` or ``"sphere"``. sigma: known reading noise (estimated by default).

    Identifiability: the flange must tilt about two axes relative to the target and the stand-off
    must vary; otherwise ``status`` is rank-deficient and ``singular_values`` shows which
    combination is lost.

    Raises:
        ValueError: eagerly, for bad shapes, non-rigid poses, NaN/inf or too few readings.
    """
    if target not in ("plane", "sphere"):
        raise ValueError(f"calibrate_laser: target must be 'plane' or 'sphere', got {target!r}")
    common.check_sigma("calibrate_laser", sigma)
    T_base_flange, correction = _checks.rigid_poses(
        "calibrate_laser T_base_flange", T_base_flange, min_count=1
    )
    n = np.shape(T_base_flange)[-3]
    if np.shape(distances) != np.shape(T_base_flange)[:-2]:
        raise ValueError(
            f"calibrate_laser distances: expected shape {np.shape(T_base_flange)[:-2]}, "
            f"got {np.shape(distances)}"
        )
    need = 9 if (target == "sphere" and radius is None) else 8
    if n < need + 1:
        raise ValueError(
            f"calibrate_laser: need at least {need + 1} readings for {need} unknowns, got {n}"
        )
    _checks.check_finite("calibrate_laser distances", distances)
    _checks.check_trailing_shape("calibrate_laser origin0", origin0, (3,))
    _checks.check_finite("calibrate_laser origin0", origin0)
    common.check_direction("calibrate_laser", "direction0", direction0)
    if radius is not None:
        if target != "sphere":
            raise ValueError(
                f"calibrate_laser: radius fixes the sphere target's radius; target={target!r} has "
                "none (leave radius out)"
            )
        _checks.check_positive("calibrate_laser: radius", radius)
    eager = not _checks.is_traced(T_base_flange, distances)
    T = jnp.asarray(T_base_flange, jnp.float64)
    dd = jnp.asarray(distances, jnp.float64)
    o0 = jnp.asarray(origin0, jnp.float64)
    u0 = common.normalize(jnp.asarray(direction0, jnp.float64))
    values, stats = common.batched(
        lambda a, b: _core_jit(a, b, o0, u0, target, radius, sigma, max_steps), (T, dd), (3, 1)
    )
    p = 5 + (3 if target == "plane" or radius is not None else 4)
    names = ("origin.x", "origin.y", "origin.z", "direction.a", "direction.b") + (
        ("normal.a", "normal.b", "offset")
        if target == "plane"
        else ("center.x", "center.y", "center.z") + (() if radius is not None else ("radius",))
    )
    assert len(names) == p
    res = LaserFit(
        **values,
        **stats._asdict(),
        target=target,
        names=names,
        unit=unit,
        input_correction=correction,
    )
    return common.raise_if_bad(res, "calibrate_laser", None, eager)
