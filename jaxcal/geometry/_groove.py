"""Tool frame from two orthogonal V-grooves traced with a tracked probe (docs/geometry.md,
'Groove-line tool frame').

``"svd"`` is the seed's method: two independent line fits, ``X = d_x``, ``Z = normalize(d_x x
d_y)``, ``Y = Z x X``, origin the touched point. ``"odr"`` fits one rigid frame to both point sets
at once (X-groove points on the frame's x axis, Y-groove points on its y axis, the touched origin on
its origin), so the axes are orthogonal by construction and the 6x6 covariance comes from the fit.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import _checks, _linalg as la
from ..lie import _se3 as se3
from ..solve import _status
from ..solve._least_squares import least_squares
from ..solve._manifold import Pose
from ..solve._result import Statistics
from . import _common as common, _line
from ._frame import FrameFit

_PARALLEL_SIN = 0.05  # |d_x x d_y| below this (about 2.9 deg) counts as parallel grooves


def _line_parts(points, hint, sigma, with_covariance):
    if with_covariance:
        line, stats = _line._core(points, hint, sigma, 1e-9)
        return (
            line["point"],
            line["direction"],
            line["basis"],
            stats.covariance,
            stats.noise_variance,
            stats.status_code,
        )
    # Estimate only: the perpendicular residuals' sum of squares is lam0 + lam1 of the scatter.
    c = jnp.mean(points, axis=0)
    q = points - c
    lam, V = la.eigh_ad(q.T @ q)
    d = _line._orient(V[:, 2], points, hint)
    n = points.shape[0]
    s2 = (lam[0] + lam[1]) / (2 * n - 4) if sigma is None else jnp.asarray(sigma) ** 2
    code = jnp.where((lam[2] <= 0) | (lam[1] > 0.5 * lam[2]), _status.DEGENERATE, _status.OK)
    return c, d, None, None, s2, code


def _common_perpendicular(c1, d1, c2, d2):
    # Closest points of two skew lines and their midpoint (docs/geometry.md, 'Groove-line tool
    # frame').
    w0 = c1 - c2
    b, e1, e2 = d1 @ d2, d1 @ w0, d2 @ w0
    den = jnp.maximum(1.0 - b * b, 1e-300)
    s = (b * e2 - e1) / den
    t = (e2 - b * e1) / den
    P1, P2 = c1 + s * d1, c2 + t * d2
    return 0.5 * (P1 + P2), jnp.sqrt(jnp.sum((P1 - P2) ** 2))


def _frame_from_lines(c1, d1, c2, d2, origin):
    z = common.normalize(jnp.cross(d1, d2))
    y = jnp.cross(z, d1)
    o = _common_perpendicular(c1, d1, c2, d2)[0] if origin is None else origin
    return se3.from_rt(jnp.stack([d1, y, z], axis=-1), o)


def _axis_reference(points, origin, hint):
    """Direction a groove axis is oriented along: ``hint``; else, with the touched ``origin``, from
    the origin towards the points' centroid (independent of the points' order); else first -> last
    point (``None``: :func:`_line._orient`'s default). Where the centroid sits on the origin's
    perpendicular plane (points on both sides), first -> last decides."""
    if hint is not None or origin is None:
        return hint
    away = jnp.mean(points, axis=0) - origin
    along = points[-1] - points[0]
    # |away . d| small next to the groove's extent: the origin lies among the points.
    c = points - jnp.mean(points, axis=0)
    spread = jnp.sqrt(jnp.max(jnp.sum(c * c, -1)))
    _, V = la.eigh_ad(c.T @ c)
    clear = jnp.abs(jnp.dot(away, V[:, 2])) > 1e-3 * spread
    return jnp.where(clear, away, along)


def _core(px, py, origin, hx, hy, sigma, origin_sigma, method):
    hx = _axis_reference(px, origin, hx)
    hy = _axis_reference(py, origin, hy)
    c1, d1, B1, S1, s21, code1 = _line_parts(px, hx, sigma, method == "svd")
    c2, d2, B2, S2, s22, code2 = _line_parts(py, hy, sigma, method == "svd")
    nx, ny = px.shape[0], py.shape[0]
    cross = jnp.sqrt(jnp.sum(jnp.cross(d1, d2) ** 2))
    parallel = cross < _PARALLEL_SIN
    ortho_err = jnp.abs(jnp.pi / 2 - jnp.arccos(jnp.clip(d1 @ d2, -1.0, 1.0)))
    gap = _common_perpendicular(c1, d1, c2, d2)[1]
    # Pooled per-coordinate noise of the two line fits (or the known sigma).
    s2 = (
        (s21 * (2 * nx - 4) + s22 * (2 * ny - 4)) / (2 * nx + 2 * ny - 8)
        if sigma is None
        else jnp.asarray(sigma) ** 2
    )
    so2 = s2 if origin_sigma is None else jnp.asarray(origin_sigma) ** 2

    if method == "svd":
        T = _frame_from_lines(c1, d1, c2, d2, origin)
        E1, E2 = B1, B2

        def build(delta):
            u1 = common.chart_unit(d1, E1[0], E1[1], delta[0:2])
            q1 = c1 + delta[2] * E1[0] + delta[3] * E1[1]
            u2 = common.chart_unit(d2, E2[0], E2[1], delta[4:6])
            q2 = c2 + delta[6] * E2[0] + delta[7] * E2[1]
            o = None if origin is None else origin + delta[8:11]
            return se3.local(T, _frame_from_lines(q1, u1, q2, u2, o))

        k = 8 if origin is None else 11
        J = jax.jacfwd(build)(jnp.zeros(k))
        blocks = [S1, S2] + ([] if origin is None else [so2 * jnp.eye(3)])
        Sin = jax.scipy.linalg.block_diag(*blocks)
        cov = J @ Sin @ J.T
        ev = la.eigh_ad(cov)[0]
        rank = jnp.sum(ev > 1e-12 * jnp.maximum(ev[-1], 1e-300))
        cond = jnp.where(ev[0] > 0, ev[-1] / jnp.where(ev[0] > 0, ev[0], 1.0), jnp.inf)
        q1 = px - c1
        q2 = py - c2
        r = jnp.concatenate(
            [
                jnp.linalg.norm(q1 - (q1 @ d1)[:, None] * d1, axis=-1),
                jnp.linalg.norm(q2 - (q2 @ d2)[:, None] * d2, axis=-1),
            ]
        )
        rms = jnp.sqrt(jnp.mean(r * r))
        steps = jnp.array(0)
        code_fit = common.nonfinite_status(T, cov)
        noise = s2
    else:
        T0 = jax.lax.stop_gradient(_frame_from_lines(c1, d1, c2, d2, origin))
        w_pts = 1.0 if sigma is None else 1.0 / jnp.asarray(sigma)
        # Origin residual weighted by its own noise relative to the points' (whitened when known).
        w_o = (
            w_pts
            if origin_sigma is None
            else ((jnp.sqrt(jax.lax.stop_gradient(s2)) if sigma is None else 1.0) / jnp.sqrt(so2))
        )

        def residual(x, data):
            px_, py_, o_ = data
            Ti = se3.inverse(x["T"].T)
            qx = se3.apply(Ti, px_)
            qy = se3.apply(Ti, py_)
            parts = [w_pts * qx[:, 1:].ravel(), w_pts * qy[:, 0::2].ravel()]
            if o_ is not None:
                parts.append(w_o * se3.apply(Ti, o_))
            return jnp.concatenate(parts)

        # Gauss-Newton: the SVD frame starts it at noise level, so no damping is needed.
        sol = least_squares(
            residual,
            {"T": Pose(T0)},
            (px, py, origin),
            recentre=0,
            max_steps=20,
            method="gn",
            noise="estimate" if sigma is None else "known",
        )
        T = sol.x["T"]
        cov, rank, cond, steps, code_fit = (
            sol.covariance,
            sol.rank,
            sol.condition,
            sol.num_steps,
            sol.status_code,
        )
        noise = sol.noise_variance * (1.0 if sigma is None else jnp.asarray(sigma) ** 2)
        Ti = se3.inverse(T)
        r = jnp.concatenate(
            [
                jnp.linalg.norm(se3.apply(Ti, px)[:, 1:], axis=-1),
                jnp.linalg.norm(se3.apply(Ti, py)[:, 0::2], axis=-1),
            ]
        )
        rms = jnp.sqrt(jnp.mean(r * r))
    code = common.combine_status(
        common.nonfinite_status(px, py, *([] if origin is None else [origin])),
        code1,
        code2,
        jnp.where(parallel, _status.DEGENERATE, _status.OK),
        code_fit,
    )
    values = dict(T=T, residual_rms=rms, orthogonality_error=ortho_err, gap=gap)
    return values, Statistics(cov, jnp.sqrt(jnp.diagonal(cov)), rank, cond, noise, steps, code)


_core_jit = jax.jit(_core, static_argnums=(7,))


def groove_frame(
    points_x: Float[Array, "... N 3"],
    points_y: Float[Array, "... M 3"],
    origin: Float[Array, "... 3"] | None = None,
    method: str = "odr",
    *,
    x_hint=None,
    y_hint=None,
    sigma: float | None = None,
    origin_sigma: float | None = None,
    unit: str = "",
) -> FrameFit:
    """Tool frame from probe-tip points along its X and Y grooves (and a touched origin point).

    Args:
        points_x, points_y: ``(..., N, 3)`` probe-tip points along the tool's X groove and Y groove,
            in one frame (camera or marker frame), ``N >= 3``.
        origin: ``(..., 3)`` the touched origin point; ``None`` puts the origin at the midpoint of
        the
            grooves' common perpendicular (``"svd"``) or at the grooves' intersection (``"odr"``).
        method: ``"svd"`` (seed: two line fits, X kept exact, Y re-orthogonalised; covariance
            propagated to first order from the line fits and the origin noise) or ``"odr"`` (one
            rigid frame fitted to all points by the foundation LM; axes orthogonal by construction).
        x_hint, y_hint: ``(3,)`` nominal directions of the axes. By default, when ``origin`` is
        given,
            each axis points from the origin towards its groove's points, so the frame does not
            depend on the order of the points (shuffled, merged or sorted files); without ``origin``
            it points from the first to the last point of each groove (keep the points in trace
            order).
        sigma: known per-coordinate noise of the groove points (estimated from residuals by
        default);
            origin_sigma: per-coordinate noise of the origin point (default: as the groove points).

    Returns:
        :class:`FrameFit` with ``T`` the tool frame in the points' frame (``T_cam_tool`` for camera
        points, ``T_marker_tool`` for marker-frame points) and a 6x6 right-perturbation covariance.

    Raises:
        ValueError: eagerly, for bad shapes, NaN/inf, fewer than 3 points per groove, points without
        a line, or (nearly) parallel grooves (less than about 3 degrees apart).
    """
    if method not in ("svd", "odr"):
        raise ValueError(f"groove_frame: method must be 'svd' or 'odr', got {method!r}")
    common.check_sigma("groove_frame", sigma)
    common.check_direction("groove_frame", "x_hint", x_hint)
    common.check_direction("groove_frame", "y_hint", y_hint)
    common.check_sigma("groove_frame", origin_sigma, "origin_sigma")
    eager = common.check_points("groove_frame points_x", points_x, 3)
    eager = common.check_points("groove_frame points_y", points_y, 3) and eager
    if origin is not None:
        _checks.check_trailing_shape("groove_frame origin", origin, (3,))
        _checks.check_finite("groove_frame origin", origin)
    if eager:
        for name, P in (("points_x", points_x), ("points_y", points_y)):
            lam = common.scatter_eigenvalues(P)
            bad = (lam[..., 2] <= 0) | (lam[..., 1] > 0.5 * lam[..., 2])
            if np.any(bad):
                raise ValueError(f"groove_frame: {name} do not form a line" + common.first_bad(bad))
        d1 = common.principal_axes(points_x)[2][..., :, 2]
        d2 = common.principal_axes(points_y)[2][..., :, 2]
        bad = np.linalg.norm(np.cross(d1, d2), axis=-1) < _PARALLEL_SIN
        if np.any(bad):
            raise ValueError(
                "groove_frame: the X and Y grooves are (nearly) parallel (less than about "
                "3 degrees apart)" + common.first_bad(bad)
            )

    def f64(a):
        return None if a is None else jnp.asarray(a, dtype=jnp.float64)

    px, py, o = f64(points_x), f64(points_y), f64(origin)
    hx, hy = f64(x_hint), f64(y_hint)
    values, stats = common.batched(
        lambda a, b, c: _core_jit(a, b, c, hx, hy, sigma, origin_sigma, method),
        (px, py, o),
        (2, 2, 1),
        ("groove_frame points_x", "points_y", "origin"),
    )
    res = FrameFit(**values, **stats._asdict(), method=f"groove-{method}", unit=unit)
    return common.raise_if_bad(
        res,
        "groove_frame",
        {
            _status.DEGENERATE: (
                "the grooves are (nearly) parallel or a groove's points do not form a line"
            ),
        },
        eager,
    )


def probe_tips(
    T_cam_probe: Float[Array, "... N 4 4"],
    tip: Float[Array, " 3"],
    T_cam_marker: Float[Array, "... 4 4"] | None = None,
) -> Array:
    """Probe-tip points ``T_cam_probe @ tip`` (camera frame), or in the marker frame
    ``inv(T_cam_marker) @ T_cam_probe @ tip`` when the marker pose is given (one pose, or one per
    probe pose). ``tip`` is in the probe's frame (e.g. from :func:`pivot_calibration`)."""
    T_cam_probe = _checks.rigid_poses("probe_tips T_cam_probe", T_cam_probe)[0]
    _checks.check_trailing_shape("probe_tips tip", tip, (3,))
    _checks.check_finite("probe_tips tip", tip)
    p = se3.apply(jnp.asarray(T_cam_probe, jnp.float64), jnp.asarray(tip, jnp.float64))
    if T_cam_marker is None:
        return p
    T_cam_marker = _checks.rigid_poses("probe_tips T_cam_marker", T_cam_marker)[0]
    M = jnp.asarray(T_cam_marker, jnp.float64)
    if M.ndim == 2:
        return se3.apply(se3.inverse(M)[None] if p.ndim == 2 else se3.inverse(M), p)
    if p.ndim > 1 and M.shape[:-2] != p.shape[:-1]:
        raise ValueError(
            f"probe_tips: T_cam_marker holds {M.shape[:-2]} poses but T_cam_probe "
            f"{p.shape[:-1]}: give one marker pose, or one per probe pose"
        )
    return se3.apply(se3.inverse(M), p)


def mean_pose(T: Float[Array, "K 4 4"], iterations: int = 3) -> tuple[Array, Array]:
    """Mean of nearby poses (iterated right-tangent average) and the covariance of that mean
    (sample covariance of the tangents / K, right perturbation).

    Raises:
        ValueError: unless ``T`` is ``(K, 4, 4)`` with ``K >= 1`` rigid, finite poses (concrete
            input only; a single pose must be passed as ``T[None]``).
    """
    if isinstance(T, (str, bytes)):
        raise TypeError(f"mean_pose: T: expected an array of 4x4 poses, got {type(T).__name__}")
    shape = np.shape(T)
    if len(shape) != 3 or shape[1:] != (4, 4):
        raise ValueError(f"mean_pose: T must be (N, 4, 4) poses with N >= 1, got shape {shape}")
    T = _checks.rigid_poses("mean_pose: T", T, min_count=1)[0]
    iterations = _checks.check_int("mean_pose: iterations", iterations, 0)
    return _mean_pose(jnp.asarray(T, jnp.float64), iterations)


@partial(jax.jit, static_argnames=("iterations",))
def _mean_pose(T, iterations):
    M = T[0]
    for _ in range(iterations):
        M = se3.retract(M, jnp.mean(se3.local(M[None], T), axis=0))
    d = se3.local(M[None], T)
    K = T.shape[0]
    cov = (d.T @ d) / max(K - 1, 1) / K
    return M, cov


def tool_frame_from_probe(
    T_cam_probe_x: Float[Array, "N 4 4"],
    T_cam_probe_y: Float[Array, "M 4 4"],
    T_cam_probe_origin: Float[Array, "... 4 4"] | None,
    T_cam_marker: Float[Array, "... 4 4"],
    tip: Float[Array, " 3"],
    method: str = "odr",
    **kwargs,
) -> FrameFit:
    """``T_marker_tool`` from tracker poses: the probe traced along the tool's X and Y grooves (and
    touching its origin; several touches are averaged) while the tool's marker is tracked.

    The probe tips are mapped to the marker frame (``inv(T_cam_marker) @ T_cam_probe @ tip``), so
    the groove frame fitted there is ``T_marker_tool = inv(T_cam_marker) @ T_cam_tool``.
    ``T_cam_marker`` is one pose or a ``(K, 4, 4)`` stack of the static tool's marker, averaged;
    with ``K >= 2`` the spread of that average is added to the covariance. ``tip``: the probe tip in
    the probe's frame (:func:`pivot_calibration`). Extra keyword arguments go to
    :func:`groove_frame`.
    """
    T_cam_marker, corr_m = _checks.rigid_poses("tool_frame_from_probe T_cam_marker", T_cam_marker)
    corrections = [corr_m]
    for name, P in (
        ("T_cam_probe_x", T_cam_probe_x),
        ("T_cam_probe_y", T_cam_probe_y),
        ("T_cam_probe_origin", T_cam_probe_origin),
    ):
        if P is not None:
            corrections.append(_checks.rigid_poses(f"tool_frame_from_probe {name}", P)[1])
    M = jnp.asarray(T_cam_marker, jnp.float64)
    cov_m = jnp.zeros((6, 6))
    if M.ndim == 3:
        M, cov_m = mean_pose(M) if M.shape[0] > 1 else (M[0], cov_m)
    px = probe_tips(T_cam_probe_x, tip, M)
    py = probe_tips(T_cam_probe_y, tip, M)
    o = None
    if T_cam_probe_origin is not None:
        po = probe_tips(
            jnp.reshape(jnp.asarray(T_cam_probe_origin, jnp.float64), (-1, 4, 4)), tip, M
        )
        o = jnp.mean(po, axis=0)
        if po.shape[0] > 1 and "origin_sigma" not in kwargs and kwargs.get("sigma") is not None:
            kwargs["origin_sigma"] = kwargs["sigma"] / np.sqrt(po.shape[0])
    fit = groove_frame(px, py, o, method, **kwargs)
    # T_marker_tool = exp(-eps) T_hat for marker noise eps (right): adds Ad(T^-1) S Ad(T^-1)^T.
    A = se3.adjoint(se3.inverse(fit.T))
    cov = fit.covariance + A @ cov_m @ A.T
    correction = max(corrections) if all(isinstance(c, float) for c in corrections) else 0.0
    return dataclasses.replace(
        fit, covariance=cov, std=jnp.sqrt(jnp.diagonal(cov)), input_correction=correction
    )
