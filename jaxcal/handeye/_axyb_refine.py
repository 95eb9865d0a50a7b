"""Joint SE(3) refinement shared by AX=YB and AXB=YCZ: sensor-side residuals, noise weights, the
linearised covariance of closed forms, identifiability helpers and the batching wrapper.

Both problems predict the sensor measurement ``B_i`` from the unknowns (``B_i = Y^-1 A_i X`` for
AX=YB, ``B_i = X^-1 A_i^-1 Y C_i Z`` for AXB=YCZ) and compare it with the measured one: per
measurement ``r_i = [Log(R_B^T R_pred) / sigma_R, (t_pred - t_B) / sigma_t]``. That is the maximum-
likelihood residual when the noise is on ``B`` as ``R Exp(d_phi)``, ``t + d_t`` with isotropic
``sigma_R`` (rad) and ``sigma_t`` (length) per component -- the model of ``jaxcal.sim`` cells.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import _checks, _compile, _linalg as la
from ..lie import _se3 as se3, _so3 as so3
from ..solve import _status
from ..solve._covariance import RANK_TOL, covariance_from_information
from ..solve._least_squares import least_squares, unweighted_residuals
from ..solve._manifold import Pose
from ._axxb_pose import NOISE_MODELS
from ._result import CalibrationResult

# Relative spread (second over first singular value of the stacked relative-rotation vectors)
# below which all motions count as being about one axis.
AXIS_SPREAD_TOL = 1e-6
# Rotation and translation components of a pose residual: one noise group each.
NOISE_GROUPS = (0, 0, 0, 1, 1, 1)


def pose_residual(B_pred, B):
    """``(N, 6)`` unweighted residual ``[Log(R_B^T R_pred), t_pred - t_B]`` per measurement."""
    R_p, t_p = se3.to_rt(B_pred)
    R_m, t_m = se3.to_rt(B)
    phi = so3.log_matrix(jnp.swapaxes(R_m, -1, -2) @ R_p)
    return jnp.concatenate([phi, t_p - t_m], -1)


def rms_parts(r):
    """RMS rotation angle and RMS translation distance of an ``(N, 6)`` residual."""
    rot = jnp.sqrt(jnp.mean(jnp.sum(r[:, :3] ** 2, -1)))
    trans = jnp.sqrt(jnp.mean(jnp.sum(r[:, 3:] ** 2, -1)))
    return rot, trans


def noise_weights(r, p, floor_t, mask=None):
    """Per-component weights ``1/sigma`` from residuals at an estimate (closed forms; dof-corrected,
    floored at ``1e-7`` rad and ``floor_t`` so a perfect fit gives large finite weights, with a
    finite gradient). ``mask`` (``(N,)``, 0 or 1): the rows that count."""
    rows = jnp.ones(r.shape[0], r.dtype) if mask is None else jnp.asarray(mask, r.dtype)
    n = jnp.sum(rows)
    sq = jnp.where(rows[:, None] > 0, r * r, 0.0)
    corr = 6 * n / jnp.maximum(6 * n - p, 1.0)
    v_rot = jnp.sum(sq[:, :3]) / jnp.maximum(3 * n, 1.0) * corr
    v_t = jnp.sum(sq[:, 3:]) / jnp.maximum(3 * n, 1.0) * corr
    s_rot = jnp.sqrt(jnp.maximum(v_rot, 1e-14))
    s_t = jnp.sqrt(jnp.maximum(v_t, floor_t**2))
    return jnp.concatenate([jnp.full(3, 1.0 / s_rot), jnp.full(3, 1.0 / s_t)])


def known_weights(noise, dtype):
    noise = jnp.asarray(noise, dtype)
    return jnp.concatenate([jnp.full(3, 1.0 / noise[0]), jnp.full(3, 1.0 / noise[1])])


def noise_model_option(noise_model: str, n: int, estimated: bool = True) -> str:
    """The estimated noise model of ``n`` poses (``noise_model="auto"`` by hand_eye's rule);
    ``estimated=False`` (known noise given) skips the pose count ``"full"`` needs."""
    from ._axxb import resolve_noise_model

    return resolve_noise_model(noise_model, n, estimated=estimated)


def translation_floor(*poses):
    """A length far below any meaningful residual: ``1e-7`` times the data's translation scale."""
    scale = sum(jnp.sqrt(jnp.mean(jnp.sum(T[..., :3, 3] ** 2, -1))) for T in poses)
    return 1e-7 * jnp.maximum(scale, 1.0e-300) + 1e-300


def refine(
    residual_fn,
    x0,
    data,
    noise,
    floor_t,
    max_steps,
    mask=None,
    recentre: int = 1,
    normal_equations=None,
    noise_model: str = "isotropic",
):
    """Joint refinement of the poses in the tuple ``x0`` on the driver (Levenberg-Marquardt);
    returns the driver's :class:`~jaxcal.solve.Solution`.

    With ``noise = (sigma_R, sigma_t)`` the residuals are whitened by it and the covariance is
    ``(J^T J)^-1``. Without, the driver estimates the two sigmas (weighted by the sigmas of the
    start's own residuals, :func:`noise_weights`): from the start itself when ``recentre=0`` (a
    closed-form start, close: one solve), else at a first optimum, then solves again whitened by
    them; the covariance is ``s^2 (J^T J)^-1``. ``mask`` (``(N,)``, 0 or 1) drops measurements.
    ``recentre``: extra solves before those (the driver's option; 0 for starts already close, e.g.
    closed forms). ``normal_equations``: the residual's closed-form ``(r, H, g)`` (driver option).
    """
    n = jax.eval_shape(lambda: residual_fn(tuple(Pose(T) for T in x0), data)).shape[0]
    rows = jnp.ones((n, 1), x0[0].dtype) if mask is None else mask[:, None].astype(x0[0].dtype)
    xs = tuple(Pose(T) for T in x0)
    if noise is not None:
        w = known_weights(noise, x0[0].dtype)[None, :] * rows
        kw = dict(noise="known")
    else:
        # The first optimum, where the driver estimates the two sigmas, must already weigh rotation
        # against translation about right: with a wrong ratio one group's noise leaks into the
        # other's residuals there (translations weighted by the data's length scale, 1 rad ~ 3.6 m
        # in the 1-sigma test's cell, inflated sigma_t by 5 %). The start's residuals (a closed
        # form, close) give that ratio; a non-finite start falls back to the length scale.
        length = floor_t * 1e7
        w_len = jnp.concatenate([jnp.ones(3, x0[0].dtype), jnp.full(3, 1.0 / length)])
        w1 = noise_weights(residual_fn(xs, data), 6 * len(x0), floor_t, rows[:, 0])
        w1 = jnp.where(jnp.all(jnp.isfinite(w1)), w1, w_len)
        w = w1[None, :] * rows
        # The driver compares the floors with the sigmas of the *weighted* residuals: 1e-7 rad and
        # floor_t in those units (floor_t itself there meant 1e-7 length^2, 1.3 mm in that cell,
        # above its 0.5 mm noise: sigma_t came out 2.6x too large).
        groups, adapt = NOISE_MODELS[noise_model]
        floor = jnp.stack([1e-7 * w1[0]] * 3 + [floor_t * w1[3]] * 3)
        kw = dict(
            noise="estimate",
            noise_groups=groups,
            noise_adapt=adapt,
            noise_floor=floor[::3] if groups == NOISE_GROUPS else floor,
            # A closed-form start (no re-centring) is close: the noise from its residuals, one
            # solve (as hand_eye); a far start estimates it at a first optimum.
            noise_at="start" if recentre == 0 else "optimum",
        )
    return least_squares(
        residual_fn,
        xs,
        data,
        weights=w,
        method="lm",
        max_steps=max_steps,
        recentre=recentre,
        normal_equations=normal_equations,
        **kw,
    )


def fit(
    residual_fn,
    x,
    data,
    noise,
    floor_t,
    max_steps,
    lm: bool,
    recentre: int = 1,
    normal_equations=None,
    noise_model: str = "isotropic",
):
    """Refine the start ``x`` (a tuple of poses) when ``lm``, else keep it, and linearise there.

    Returns ``(x, cov, std, rank, condition, s2, steps, code, residuals)``; rank and covariance by
    the driver's unit-scaled rule (``RANK_DEFICIENT`` below ``6 len(x)``); ``residuals`` are the
    unweighted ones at ``x``.
    """
    p = 6 * len(x)
    if lm:
        sol = refine(
            residual_fn,
            x,
            data,
            noise,
            floor_t,
            max_steps,
            recentre=recentre,
            normal_equations=normal_equations,
            noise_model=noise_model,
        )
        x = tuple(sol.x)
        cov, std, rank, cond, s2 = (
            sol.covariance,
            sol.std,
            sol.rank,
            sol.condition,
            sol.noise_variance,
        )
        code, steps = sol.status_code, sol.num_steps
        residuals = unweighted_residuals(sol)  # no second evaluation of the residual
        if residuals is None:  # whitening matrices (noise_model "full")
            residuals = residual_fn(tuple(Pose(T) for T in x), data)
    else:
        r0 = residual_fn(tuple(Pose(T) for T in x), data)
        w = known_weights(noise, x[0].dtype) if noise is not None else noise_weights(r0, p, floor_t)
        cov, std, rank, cond, s2 = linearised(residual_fn, x, data, w, noise is not None)
        code = jnp.where(rank < p, _status.RANK_DEFICIENT, _status.OK)
        steps = 0
        residuals = r0
    return x, cov, std, rank, cond, s2, steps, code, residuals


def linearised(residual_fn, x, data, weights, known):
    """Covariance, std, rank and condition at the estimate ``x`` (a tuple of poses), by the driver's
    unit-scaled rule (:func:`jaxcal.solve._covariance.covariance_from_information`); directions the
    data leave undetermined get infinite variance. ``s^2 = |r|^2 / (m - p)`` scales the covariance
    unless the noise is ``known``.
    """
    p = 6 * len(x)

    def chart(delta):
        xs = tuple(Pose(se3.retract(T, delta[6 * k : 6 * k + 6])) for k, T in enumerate(x))
        return (residual_fn(xs, data) * weights).ravel()

    zeros = jnp.zeros(p, x[0].dtype)
    r = chart(zeros)
    J = jax.jacfwd(chart)(zeros)
    s2 = jnp.array(1.0, r.dtype) if known else jnp.sum(r * r) / max(r.size - p, 1)
    cov, std, rank, condition = covariance_from_information(J.T @ J, s2, RANK_TOL)
    return cov, std, rank, condition, s2


def axis_spread(T):
    """Relative spread of rotation axes of the motions ``T_0^-1 T_i``: ``sigma_2 / sigma_1`` of the
    stacked rotation vectors (0 when all motions are about one axis, or there is no rotation)."""
    R = T[..., :3, :3]
    w = so3.log_matrix(jnp.swapaxes(R[:1], -1, -2) @ R)
    s = jnp.sqrt(jnp.maximum(la.eigh(w.T @ w)[0][::-1], 0.0))  # singular values, descending
    return jnp.where(s[0] > 1e-12, s[1] / jnp.where(s[0] > 1e-12, s[0], 1.0), 0.0)


def same_pose(T, tol):
    """``(N, N)`` boolean: poses ``i`` and ``j`` agree within ``tol`` (rotation entries, and
    translation relative to the data's translation scale)."""
    R, t = se3.to_rt(T)
    dR = jnp.max(jnp.abs(R[:, None] - R[None]), axis=(-2, -1))
    scale = jnp.maximum(jnp.max(jnp.linalg.norm(t, axis=-1)), 1.0e-300)
    dt = jnp.max(jnp.abs(t[:, None] - t[None]), axis=-1) / scale
    return (dR <= tol) & (dt <= tol)


def result(x, cov, std, r_raw, rank, condition, s2, steps, code, method, unit):
    rot, trans = rms_parts(r_raw)
    n = r_raw.shape[0]
    names = ("X", "Y", "Z")
    kw = {names[k]: T for k, T in enumerate(x)}
    return CalibrationResult(
        X=kw["X"],
        Y=kw.get("Y"),
        Z=kw.get("Z"),
        covariance=cov,
        std=std,
        residual_rms_rotation=rot,
        residual_rms_translation=trans,
        rank=jnp.asarray(rank, jnp.int32),
        condition=condition,
        noise_variance=s2,
        num_steps=jnp.asarray(steps, jnp.int32),
        num_used=jnp.asarray(n, jnp.int32),
        num_rejected=jnp.asarray(0, jnp.int32),
        inliers=jnp.ones(n, bool),
        status_code=jnp.asarray(code, jnp.int32),
        method=method,
        unit=unit,
    )


def finite_code(code, *arrays):
    ok = jnp.all(jnp.asarray([jnp.all(jnp.isfinite(a)) for a in arrays]))
    return jnp.where(ok, code, _status.NONFINITE)


def batched(fn, arrays, n_lead):
    """Apply ``fn(*arrays)`` over ``n_lead`` leading batch dimensions of every array."""
    for _ in range(n_lead):
        fn = jax.vmap(fn)
    return fn(*arrays)


def one_problem(n_lead_at: int):
    """``_compile.jit_by_size``'s ``one_problem`` for ``_run(arrays, ...)`` whose positional
    argument ``n_lead_at`` is the batch rank: each array of ``arrays`` per problem, rank 0."""

    def split(args, kwargs):
        arrays, n_lead = args[0], args[n_lead_at]
        if n_lead == 0:
            return None
        lead, per_problem = _compile.problems_along(arrays, n_lead)
        rest = list(args[1:])
        rest[n_lead_at - 1] = 0
        return lead, [((one, *rest), kwargs) for one in per_problem]

    return split


def check_noise(noise):
    if noise is None:
        return None
    if _checks.is_traced(noise):
        return jnp.asarray(noise)
    arr = np.asarray(noise, dtype=np.float64)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(
            f"noise must be (sigma_rotation_rad, sigma_translation) with both > 0, got {noise!r}"
        )
    return jnp.asarray(arr)


def check_stack(names_values, min_count):
    """Validate equally long stacks of poses and snap them onto SE(3) (``_checks.rigid_poses``:
    6-digit or float32 rotations pass); return them as float64 arrays, the batch rank and the
    largest correction applied."""
    arrays, correction = [], 0.0
    for name, value in names_values:
        fixed, corr = _checks.rigid_poses(name, value, min_count=min_count)
        arrays.append(jnp.asarray(fixed, jnp.float64))
        correction = max(correction, corr)
    shapes = {a.shape for a in arrays}
    if len(shapes) != 1:
        desc = ", ".join(
            f"{n} {tuple(a.shape)}" for (n, _), a in zip(names_values, arrays, strict=True)
        )
        raise ValueError(f"pose stacks must have the same shape (..., N, 4, 4): got {desc}")
    return arrays, arrays[0].ndim - 3, correction


def undetermined_names(std, unknowns):
    """``"X rotation x, Y translation z"``: tangent coordinates with infinite variance."""
    std = np.asarray(std)
    axes = [
        "rotation x",
        "rotation y",
        "rotation z",
        "translation x",
        "translation y",
        "translation z",
    ]
    out = [
        f"{u} {axes[k]}"
        for i, u in enumerate(unknowns)
        for k in range(6)
        if not np.isfinite(std[6 * i + k])
    ]
    return ", ".join(out)
