"""Hand-eye calibration AX = XB: five closed forms, maximum-likelihood refinement with covariance,
outlier rejection, batched and differentiable.

``solve_axxb(A, B)`` works on motion pairs ``A_k X = X B_k``; ``hand_eye(T_base_gripper,
T_cam_target)`` on absolute poses, building the motions as docs/handeye.md ('Frames and motions')
defines and, for ``method="lm"``, refining in the absolute-pose form ``G_i X C_i = Y`` (one residual
per pose, the sensor-noise model; ``Y`` is the fixed target pose). See docs/handeye.md for the
methods.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import _checks, _compile
from .._branch import cond_any
from ..solve import _robust, _status
from . import (
    _axxb_closed as cf,
    _axxb_motion as motion_form,
    _axxb_pose as pose_form,
    _axxb_ransac as ransac_,
    _motions as mo,
)
from ._result import CalibrationResult

__all__ = ["solve_axxb", "hand_eye"]

METHODS = cf.METHODS + ("lm",)
ROBUST = ("auto",) + _robust.ROBUST_LOSSES
# robust="auto": a measurement whose residual block, studentized against the others (see _screen),
# has a squared norm of normal scores beyond the 99.999 % point of chi-square with 6 dof is
# suspect; a problem with any is solved again with this loss (IRLS).
# Cauchy, not Huber: 20 % boards read flipped left Huber 0.45 deg off, Cauchy 0.10 (clean 0.08).
AUTO_LOSS = "cauchy"
# chi2.ppf(0.99999, 6): about n * 1e-5 of clean n-pose problems flagged (each then pays a robust
# solve): none of 4000 clean 8-, 12- or 20-pose problems, 0.03 % of 40-pose ones (simulated).
AUTO_CUTOFF = 33.107
# Degrees of freedom per residual component taken by the fit, besides the mean (hand-eye's 12
# unknowns over 6 components, whose constant part Y absorbs; AX=XB's 6 unknowns and the mean).
_FIT_DOF = 1.0
# Below this residual (rad, and times the data's length scale) a measurement is never suspect: the
# round-off of exact data, whose median scale can be arbitrarily small.
AUTO_ABS_FLOOR = 1e-7
# A measurement keeping less than this IRLS weight counts as down-weighted (r.outliers).
OUTLIER_WEIGHT = 0.5
MIN_ANGLE = float(np.radians(2.0))
MIN_AXIS_ANGLE = float(np.radians(2.0))


class _Config(NamedTuple):
    """Static options (one compilation each); the closed form and the setup are run-time
    arguments."""

    lm: bool
    linear_init: bool
    pairs: str
    robust: str | None
    robust_threshold_given: bool  # its value is a run-time argument (limits[2])
    ransac: bool
    ransac_iterations: int
    threshold_given: bool
    noise_known: bool
    # The sensor noise model: "sigmas"/"covariance" (given) or a pose_form.NOISE_MODELS key
    # (estimated); robot_known: robot-pose noise given (errors in variables, first order).
    noise_kind: str = "isotropic"
    robot_known: bool = False
    # Set by the single-problem program only (_batched): forms that compile quicker, run slower.
    compact: bool = False

    def compact_(self) -> _Config:
        return self._replace(compact=True)


# --------------------------------------------------------------------------------------------
# One problem (traced; the public functions vmap these over batch dimensions)
# --------------------------------------------------------------------------------------------


def _status_code(diag_code, finite, rank, converged):
    # WEAK (nearly parallel axes) is an answer: it says so unless the solve did not converge; its
    # covariance carries the weak direction (finite but large, or infinite where rank < 6).
    weak = diag_code == _status.WEAK
    return jnp.where(
        ~finite,
        _status.NONFINITE,
        jnp.where(
            (diag_code != _status.OK) & ~weak,
            diag_code,
            jnp.where(
                weak,
                jnp.where(converged, _status.WEAK, _status.MAX_STEPS),
                jnp.where(
                    rank < 6,
                    _status.RANK_DEFICIENT,
                    jnp.where(converged, _status.OK, _status.MAX_STEPS),
                ),
            ),
        ),
    ).astype(jnp.int32)


def _screen(z, raw, mask, length_scale):
    """``(N,)`` measurements beyond :data:`AUTO_CUTOFF`, from residual blocks ``z`` ``(N, 6)`` at
    the non-robust answer.

    First each component is centred on its median and scaled by its robust scale (``1.4826 median
    |z_k - c_k|``); the measurements within the cutoff there are the reference set. Each
    measurement is then studentized against the reference set without itself (leave-one-out, so an
    outlier cannot inflate its own yardstick): per component ``t = (z - mean) / (sd sqrt(1 + 1/n))``
    over the ``n`` others, Student's t with ``n - 1 -`` :data:`_FIT_DOF` degrees of freedom (the
    fitted unknowns' share), turned into the normal score of the same tail probability. The squared
    norm of the 6 scores is tested against chi-square with 6 dof: with 6 scales estimated from few
    measurements the plain ``((z - mean) / sd)^2`` is far heavier-tailed than chi-square (it
    flagged 14.8 % of clean 8-pose problems and 1.4 % of 20-pose ones; these scores none of 4000
    at 8, 12 or 20 poses and 0.03 % at 40, simulated). A measurement whose raw residual ``raw``
    ``(N, 6)`` is below :data:`AUTO_ABS_FLOOR` (rad / times ``length_scale``) in both parts is
    never suspect (round-off of exact data). Not differentiated (a discrete choice)."""
    z, raw = jax.lax.stop_gradient(z), jax.lax.stop_gradient(raw)
    live = mask > 0
    zl = jnp.where(live[:, None], z, jnp.nan)
    c0 = _robust.nanmedian(zl)
    s0 = 1.4826 * _robust.nanmedian(jnp.abs(zl - c0))
    d2_robust = jnp.sum(((z - c0) / jnp.maximum(s0, 1e-300)) ** 2, -1)
    keep = (live & (d2_robust <= AUTO_CUTOFF)).astype(z.dtype)[:, None]
    # The reference set's sums, less each measurement's own share where it is in the set.
    n_ref, sum_ref = jnp.sum(keep), jnp.sum(keep * z, 0)
    n_o = n_ref - keep
    mean_o = (sum_ref - keep * z) / jnp.maximum(n_o, 1.0)
    # Deviations about the full set's mean (numerically safer than raw second moments), shifted
    # to the others' mean: sum_o (z - m_o)^2 = sum_o (z - m)^2 - n_o (m_o - m)^2.
    mean = sum_ref / jnp.maximum(n_ref, 1.0)
    ss = jnp.sum(keep * (z - mean) ** 2, 0) - keep * (z - mean) ** 2
    ss_o = jnp.maximum(ss - n_o * (mean_o - mean) ** 2, 0.0)
    nu = n_o - 1.0 - _FIT_DOF
    testable = nu >= 1.0
    nu_s = jnp.where(testable, nu, 1.0)
    sd = jnp.sqrt(ss_o / nu_s * (1.0 + 1.0 / jnp.maximum(n_o, 1.0)))
    t2 = ((z - mean_o) / jnp.maximum(sd, 1e-300)) ** 2
    # The normal score with Student's tail (Hill 1970, CACM Algorithm 396: w = (nu - 1/2) ln(1 +
    # t^2/nu), z = sqrt(w) (1 + (w + 3) / (48 (nu - 1/2)^2))); z^2 within 0.2 % of the exact one
    # for nu >= 8 and 2 % for nu >= 5 at tails down to 1e-8, without betainc's cost under vmap
    # (280 us per 20-pose problem).
    a = nu_s - 0.5
    w = a * jnp.log1p(t2 / nu_s)
    score2 = w * (1.0 + (w + 3.0) / (48.0 * a * a)) ** 2
    d2 = jnp.sum(jnp.where(testable, score2, 0.0), -1)
    big = (jnp.linalg.norm(raw[:, :3], axis=-1) > AUTO_ABS_FLOOR) | (
        jnp.linalg.norm(raw[:, 3:], axis=-1) > AUTO_ABS_FLOOR * length_scale
    )
    return live & big & (d2 > AUTO_CUTOFF)


def _target_frame_residuals(raw, C):
    """``(N, 6)`` pose residuals in the target frame, ``R_C^T [Log(R_C R_P^T), t_C - t_P]``, from
    the camera-frame ones ``raw`` (the solver's, at its last evaluation: no residual evaluated
    again): an error of the target pose ``Y`` (which outliers pull, e.g. boards read flipped all
    about their own normal) is the same offset in every row, so a median-centred screen of these
    sees through it."""
    RCt = jnp.swapaxes(C[:, :3, :3], -1, -2)
    return jnp.concatenate([mo.mv(RCt, raw[:, :3]), mo.mv(RCt, raw[:, 3:])], -1)


def _weak_start(G, C, star, rotating, X_ref, inliers):
    """``(X0, Y0)`` for weak motions: Daniilidis' closed form on the N-1 motions from the first pose
    (signs aligned by the rotation of ``X_ref``), the target pose averaged."""
    X = cf.daniilidis(star, rotating.astype(G.dtype), X_ref[:3, :3])
    return X, mo.target_pose(X, G, C, inliers.astype(G.dtype))


def _hand_eye_one(T_bg, C, valid, noise, threshold, key, closed, eye_to_hand, limits, cfg: _Config):
    # limits: (min_angle, min_axis_angle, robust_threshold), run-time so new values never recompile.
    G = mo.robot_poses(T_bg, eye_to_hand)
    n = G.shape[0]
    min_angle, min_axis_angle = limits[0], limits[1]
    thr = threshold if cfg.threshold_given else None
    lm = cfg.lm
    linear = lm and cfg.linear_init
    if not linear:
        i, j = mo.pair_indices(n, cfg.pairs)
        motions = mo.from_poses(G, C, i, j)
    refine = partial(
        pose_form.refine,
        noise=noise[0],
        noise_kind=cfg.noise_kind,
        robot_noise=noise[1] if cfg.robot_known else None,
        eye_to_hand=eye_to_hand,
        robust=cfg.robust,
        robust_threshold=limits[2] if cfg.robust_threshold_given else None,
        robust_scale=cfg.ransac,
        compact=cfg.compact,
    )

    def start(inliers):
        """``(X, Y, rotating, diagnosis)`` on the poses in ``inliers``."""
        if linear:
            star, valid = mo.star(G, C, inliers)
            rotating, diag = mo.diagnose(star, valid, min_angle, min_axis_angle)
            X0, Y0 = pose_form.linear_start(G, C, inliers)
            # Nearly parallel axes leave Andreff's rotation about the common axis to the noise, and
            # the noise estimated at such a start is too large for rotations: Daniilidis' dual
            # quaternions also use the translations. A branch also batched: as lax.cond, a batch
            # would pay for it in every problem (38 of 141 us per problem, one core, 1000 x 20).
            X0, Y0 = cond_any(
                diag.code == _status.WEAK,
                lambda G, C, star, rotating, X0, Y0, inliers: _weak_start(
                    G, C, star, rotating, X0, inliers
                ),
                lambda G, C, star, rotating, X0, Y0, inliers: (X0, Y0),
                G,
                C,
                star,
                rotating,
                X0,
                Y0,
                inliers,
            )
            return X0, Y0, rotating, diag
        rotating, diag = mo.diagnose(motions, inliers[i] & inliers[j], min_angle, min_axis_angle)
        X = cf.solve(closed, motions, rotating.astype(G.dtype))
        return X, mo.target_pose(X, G, C, inliers.astype(G.dtype)), rotating, diag

    inliers = valid
    if cfg.ransac:
        inliers = ransac_.from_poses(
            G, C, key, cfg.ransac_iterations, min_angle, min_axis_angle, thr
        )
        X, Y, _, _ = start(inliers)
        if lm:
            refit = refine(G, C, X, Y, inliers.astype(G.dtype))
            X, Y = refit.X, refit.Y
        res = mo.pose_residuals(X, Y, G, C)
        inliers = ransac_.reclassify(
            res, inliers.astype(G.dtype), thr, mo.length_scale(C[:, :3, 3])
        )
        if lm:
            _, _, rotating, diag = start(inliers)  # keeps the refined start; screens the rest
        else:
            X, Y, rotating, diag = start(inliers)
    else:
        X, Y, rotating, diag = start(inliers)
    mask = inliers.astype(G.dtype)

    if lm:
        fit = refine(G, C, X, Y, mask)
        X, Y, steps, converged = fit.X, fit.Y, fit.num_steps, fit.converged
        cov, std, rank, cond, s2, rms_r, rms_t = fit.stats
        if cfg.robust is not None:
            # Robust down-weighting counts as rejection where a measurement keeps < 10 % weight.
            outliers = valid & (~inliers | (fit.robust_weights < OUTLIER_WEIGHT))
            inliers = inliers & (fit.robust_weights >= 0.1)
        elif cfg.ransac:
            outliers = valid & ~inliers
        else:  # robust="auto"'s screen (the caller clears it for robust=None)
            # Per-pose covariances (given, or the robot's share): screened whitened.
            if cfg.noise_kind in ("covariance", "robot") or cfg.robot_known:
                z = fit.whitened
            else:
                z = _target_frame_residuals(fit.raw, C)
            outliers = _screen(z, fit.raw, mask, mo.length_scale(C[:, :3, 3]))
        num_used = jnp.sum(inliers)
        num_rejected = jnp.sum(valid) - num_used
    else:
        if cfg.noise_known or cfg.robot_known:
            w, kw = pose_form.start_weights(
                G,
                C,
                X,
                Y,
                mask,
                noise[0],
                noise[1],
                eye_to_hand,
                noise_kind=cfg.noise_kind,
                robot_known=cfg.robot_known,
            )
            known = kw["noise"] == "known"
        else:  # a closed form's covariance, as if the noise were isotropic
            res = mo.pose_residuals(X, Y, G, C)
            w = pose_form.block_weights(
                *pose_form.residual_weights(
                    res[:, :3], res[:, 3:], mask, cfg.ransac, mo.length_scale(C[:, :3, 3])
                )
            )
            known = False
        _, _, rank, cond, s2, rms_r, rms_t = pose_form.statistics(X, Y, G, C, w, mask, known)
        cov = jnp.full((6, 6), jnp.nan, G.dtype)
        std = jnp.full(6, jnp.nan, G.dtype)
        steps = jnp.array(0, jnp.int32)
        converged = jnp.array(True)
        num_used = jnp.sum(rotating)
        num_rejected = diag.num_motions - num_used  # valid (unpadded) pairs that were skipped
        outliers = valid & ~inliers
    finite = jnp.all(jnp.isfinite(X)) & jnp.all(jnp.isfinite(Y))
    result = CalibrationResult(
        X=X,
        Y=None,
        Z=None,
        covariance=cov,
        std=std,
        residual_rms_rotation=rms_r,
        residual_rms_translation=rms_t,
        rank=rank,
        condition=cond,
        noise_variance=s2,
        num_steps=steps,
        num_used=num_used.astype(jnp.int32),
        num_rejected=jnp.asarray(num_rejected).astype(jnp.int32),
        inliers=inliers,
        outliers=outliers,
        status_code=_status_code(diag.code, finite, rank, converged),
    )
    return result, diag


def _axxb_one(A, B, valid, noise, threshold, key, closed, eye_to_hand, limits, cfg: _Config):
    del eye_to_hand  # motions are given
    motion_noise = jnp.stack([noise[0][0], noise[0][3]])  # (sigma_rot, sigma_trans)
    min_angle, min_axis_angle = limits[0], limits[1]
    motions = mo.from_matrices(A, B)
    thr = threshold if cfg.threshold_given else None
    lm = cfg.lm
    refine = partial(
        motion_form.refine,
        noise=motion_noise,
        noise_known=cfg.noise_known,
        noise_model=cfg.noise_kind,
        robust=cfg.robust,
        robust_threshold=limits[2] if cfg.robust_threshold_given else None,
        robust_scale=cfg.ransac,
    )

    def closed_form(inliers):
        rotating, diag = mo.diagnose(motions, inliers, min_angle, min_axis_angle)
        return cf.solve(closed, motions, rotating.astype(A.dtype)), rotating, diag

    inliers = valid
    if cfg.ransac:
        inliers = ransac_.from_motions(
            motions, key, cfg.ransac_iterations, min_angle, min_axis_angle, thr
        )
        X, _, _ = closed_form(inliers)
        if lm:
            X = refine(motions, X, inliers.astype(A.dtype))[0]
        res = mo.motion_residuals(X, motions)
        inliers = ransac_.reclassify(
            res, inliers.astype(A.dtype), thr, mo.length_scale(motions.tA, motions.tB)
        )
        if lm:
            _, rotating, diag = closed_form(inliers)
        else:
            X, rotating, diag = closed_form(inliers)
    else:
        X, rotating, diag = closed_form(inliers)
    mask = inliers.astype(A.dtype)

    if lm:
        X, wts, steps, converged, block_w = refine(motions, X, mask)
        if cfg.robust is not None:
            outliers = valid & (~inliers | (block_w < OUTLIER_WEIGHT))
            inliers = inliers & (block_w >= 0.1)
        elif cfg.ransac:
            outliers = valid & ~inliers
        else:  # robust="auto"'s screen (the caller clears it for robust=None)
            raw = mo.motion_residuals(X, motions)
            outliers = _screen(raw, raw, mask, mo.length_scale(motions.tA, motions.tB))
        cov, std, rank, cond, s2, rms_r, rms_t = motion_form.statistics(
            X, motions, wts, mask, cfg.noise_known
        )
        num_used = jnp.sum(inliers)
        num_rejected = jnp.sum(valid) - num_used
    else:
        wts = motion_form.weights(X, motions, mask, motion_noise, cfg.noise_known, cfg.ransac)
        _, _, rank, cond, s2, rms_r, rms_t = motion_form.statistics(
            X, motions, wts, mask, cfg.noise_known
        )
        cov = jnp.full((6, 6), jnp.nan, A.dtype)
        std = jnp.full(6, jnp.nan, A.dtype)
        steps = jnp.array(0, jnp.int32)
        converged = jnp.array(True)
        num_used = jnp.sum(rotating)
        num_rejected = jnp.sum(valid) - num_used
        outliers = valid & ~inliers
    finite = jnp.all(jnp.isfinite(X))
    result = CalibrationResult(
        X=X,
        Y=None,
        Z=None,
        covariance=cov,
        std=std,
        residual_rms_rotation=rms_r,
        residual_rms_translation=rms_t,
        rank=rank,
        condition=cond,
        noise_variance=s2,
        num_steps=steps,
        num_used=num_used.astype(jnp.int32),
        num_rejected=jnp.asarray(num_rejected).astype(jnp.int32),
        inliers=inliers,
        outliers=outliers,
        status_code=_status_code(diag.code, finite, rank, converged),
    )
    return result, diag


def _batched(one):
    """jit once per configuration; vmap over however many leading batch dimensions there are."""

    def run(P, Q, valid, noise, threshold, key, closed, eye_to_hand, limits, cfg):
        f = partial(one, cfg=cfg)
        for _ in range(P.ndim - 3):
            f = jax.vmap(f, in_axes=(0, 0, None, None, None, None, None, None, None))
        return f(P, Q, valid, noise, threshold, key, closed, eye_to_hand, limits)

    def run_small(P, Q, valid, noise, threshold, key, closed, eye_to_hand, limits, cfg):
        return run(P, Q, valid, noise, threshold, key, closed, eye_to_hand, limits, cfg.compact_())

    # One problem or a few (a first call is compile time): XLA's quick-compiling options and the
    # compact forms.
    return _compile.jit_by_size(
        run,
        lambda P, *_: _compile.batch_size(P.shape, P.ndim - 3),
        small=run_small,
        static_argnames="cfg",
        batch_args=(0, 1),
        one_problem=_one_problem,
        name=f"{one.__module__}.{one.__qualname__}",
    )


def _one_problem(args, kwargs):
    """A small batch's problems one by one (``_compile.jit_by_size``): the poses ``P``, ``Q``
    (``(*lead, n, 4, 4)``) per problem, everything else shared."""
    P, Q, *rest = args
    if np.ndim(P) == 3:
        return None
    lead, pairs = _compile.problems_along((P, Q), np.ndim(P) - 3)
    return lead, [((p, q, *rest), kwargs) for p, q in pairs]


_hand_eye_jit = _batched(_hand_eye_one)
_axxb_jit = _batched(_axxb_one)


# --------------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------------


def _pair_of_positive(name, value):
    if value is None:
        return None
    if _checks.is_traced(value):
        return jnp.asarray(value, jnp.float64).reshape(2)
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(
            f"{name} must be (rotation_rad, translation), two positive numbers, got {value!r}"
        )
    return arr


def _config(
    method,
    init,
    setup,
    pairs,
    robust,
    robust_threshold,
    ransac,
    ransac_iterations,
    threshold_given,
    min_angle,
    min_axis_angle,
    noise_known,
    unit,
    inits,
):
    """Validate the options; returns ``(static config, closed-form index, eye_to_hand, robust
    threshold)`` (the threshold a run-time value, NaN when not given)."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if init not in inits:
        raise ValueError(f"init must be one of {inits}, got {init!r}")
    if setup not in mo.SETUPS:
        raise ValueError(f"setup must be one of {mo.SETUPS}, got {setup!r}")
    if pairs not in mo.PAIRS:
        raise ValueError(f"pairs must be one of {mo.PAIRS}, got {pairs!r}")
    if robust is not None and robust not in ROBUST:
        raise ValueError(f"robust must be None or one of {ROBUST}, got {robust!r}")
    if robust == "auto" and (method != "lm" or ransac):
        robust = None  # closed forms have no loss; RANSAC is the outlier treatment there
    if robust is not None and method != "lm":
        raise ValueError(
            f"robust={robust!r} needs method='lm' (closed forms have no loss); use ransac=True"
        )
    if int(ransac_iterations) < 1:
        raise ValueError(f"ransac_iterations must be positive, got {ransac_iterations}")
    if robust_threshold is not None:
        _checks.check_positive("robust_threshold", robust_threshold)
    if not (min_angle >= 0 and min_axis_angle >= 0):
        raise ValueError("min_angle and min_axis_angle must be non-negative (radians)")
    lm = method == "lm"
    closed = init if lm else method
    cfg = _Config(
        lm,
        closed == "linear",
        pairs,
        robust,
        robust_threshold is not None,
        bool(ransac),
        int(ransac_iterations),
        threshold_given,
        noise_known,
    )
    index = cf.METHODS.index(closed) if closed in cf.METHODS else 0
    value = np.nan if robust_threshold is None else float(robust_threshold)
    return cfg, index, setup == "eye_to_hand", value


_DEFAULT_KEY = np.zeros(2, np.uint32)  # jax.random.PRNGKey(0), without an eager dispatch per call

# Batches: the number of poses is padded up to these (masked) so that a new number of poses seldom
# compiles anew. A batch's run time grows with the padded size, so the steps are at most 25 %
# (4, 5, 6, 7 times powers of 2): the coarser 1.5x steps had 20 poses run as 24 (+17 % per call).
_BUCKETS = tuple(sorted({k << j for k in (4, 5, 6, 7) for j in range(9)}))

# One problem at a time the cost is the per-operation overhead, not the padded size: few, coarse
# buckets, so that calibrating data sets of many sizes compiles two or three programs.
_SINGLE_BUCKETS = (24, 64, 256, 1024)

# A batch's subset of problems re-solved by robust="auto" is padded to one of these counts (each a
# program of its own; few are ever needed).
_SUBSET_BUCKETS = (4, 8, 16, 32, 64, 128, 256, 512, 1024)


def _next_bucket(n: int, buckets: tuple[int, ...]) -> int:
    """The first of ``buckets`` (ascending) that holds ``n``; ``n`` itself beyond the last."""
    return next((b for b in buckets if b >= n), n)


def bucket_size(n: int, single: bool = False) -> int:
    """The padded size for ``n`` measurements: the next bucket (``n`` itself beyond the last);
    ``single``: for one problem (coarser buckets)."""
    return _next_bucket(n, _SINGLE_BUCKETS if single else _BUCKETS)


def _pad(T, n_to):
    """Append identity poses along the measurement axis (``-3``) up to ``n_to``."""
    n = T.shape[-3]
    if n_to == n:
        return T
    eye = np.broadcast_to(np.eye(4), T.shape[:-3] + (n_to - n, 4, 4))
    return np.concatenate([T, eye], axis=-3)


NOISE_MODELS = ("auto", "isotropic", "per_axis", "full", "robot")
# noise_model="auto": one rotation and one translation variance, split per axis where Bartlett's
# test on the residuals rejects equal variances, and from AUTO_FULL poses on a full 6x6 covariance
# where the test of uncorrelated axes rejects them (docs/handeye.md, 'Noise models'). hand_eye
# eye-to-hand from AUTO_ROBOT poses on: "robot" (the robot poses' noise estimated too). There the
# robot's noise reaches the camera frame through the moving camera-to-gripper transform, so no
# constant camera covariance absorbs it (200 simulated cells, 0.0005 rad / 0.3 mm robot noise:
# median X error 0.915x -> 0.86x the best closed form with the robot's share modelled);
# eye-in-hand it enters through the constant X and per-axis camera variances absorb most of it.
AUTO_FULL = 50
AUTO_ROBOT = 12
# noise_model="full" asked for: below this many poses (motions) the 6x6 sample covariance of the
# residuals (nu = N - 2 dof, as Bartlett's test counts them) is singular or nearly so, and the
# whitened covariance of X collapses (3 poses: 1-sigma 1e-6 mm for 0.5 mm noise) or is infinite.
MIN_FULL = 8


def resolve_noise_model(
    noise_model: str, n: int, robot_side: bool | None = None, estimated: bool = True
) -> str:
    """The estimated noise model for ``n`` poses (``"auto"`` resolved by its rule).
    ``robot_side``: whether the robot is eye-to-hand's (True) or eye-in-hand's (False) in
    hand_eye's pose form; ``None`` where the solver has no robot-noise model (motions, AX=YB).
    ``estimated=False``: the noise is given, so ``"full"`` estimates nothing and needs no
    :data:`MIN_FULL` poses (the name is still checked)."""
    if noise_model not in NOISE_MODELS:
        raise ValueError(f"noise_model must be one of {NOISE_MODELS}, got {noise_model!r}")
    if noise_model == "robot" and robot_side is None:
        raise ValueError(
            "noise_model='robot' needs the robot poses (jaxcal.hand_eye); this solver has "
            "'auto', 'isotropic', 'per_axis' and 'full'"
        )
    if estimated and noise_model == "full" and n < MIN_FULL:
        raise ValueError(
            f"noise_model='full' estimates a 6x6 noise covariance (21 parameters) from the "
            f"residuals: it needs at least {MIN_FULL} poses (motions for solve_axxb), got {n}; "
            "use 'isotropic' or 'per_axis', or pass the known noise="
        )
    if noise_model != "auto":
        return noise_model
    if robot_side and n >= AUTO_ROBOT:
        return "robot"
    return "auto_full" if n >= AUTO_FULL else "auto"


def _noise_spec(noise, noise_model, n, n_pad, traced, allow_covariance, robot_side=None):
    """``(kind, camera noise)`` for the jitted core: ``("sigmas", (6,))`` standard deviations of
    the camera-frame residual, ``("covariance", (n_pad, 6, 6))``, or an estimated model with a
    placeholder."""
    if noise is None:
        return resolve_noise_model(noise_model, n, robot_side), np.ones(6)
    shape = np.shape(noise)
    if shape not in ((2,), (6,), (6, 6), (n, 6, 6)):
        raise ValueError(
            "noise must be (sigma_rot, sigma_trans), 6 standard deviations (camera frame, "
            f"[rotation, translation]), a (6, 6) or ({n}, 6, 6) covariance; got shape {shape}"
        )
    if len(shape) == 1:
        arr = _pair_of_positive("noise", noise) if shape == (2,) else None
        if arr is None:
            arr = jnp.asarray(noise, jnp.float64) if traced else np.asarray(noise, np.float64)
            if not traced and not (np.all(np.isfinite(arr)) and np.all(arr > 0)):
                raise ValueError(f"noise standard deviations must be positive, got {noise!r}")
        elif traced:
            arr = jnp.repeat(arr, 3)
        else:
            arr = np.repeat(arr, 3)
        return "sigmas", arr
    if not allow_covariance:
        raise ValueError("solve_axxb: noise must be (sigma_rot, sigma_trans) or 6 sigmas")
    if traced:
        return "covariance", jnp.broadcast_to(jnp.asarray(noise, jnp.float64), (n, 6, 6))
    cov = np.broadcast_to(np.asarray(noise, np.float64), (n, 6, 6))
    if not np.all(np.isfinite(cov)) or not np.allclose(cov, np.swapaxes(cov, -1, -2)):
        raise ValueError("noise covariance must be finite and symmetric")
    if np.any(np.linalg.eigvalsh(cov)[..., 0] <= 0):
        raise ValueError("noise covariance must be positive definite")
    pad = np.broadcast_to(np.eye(6), (n_pad - n, 6, 6))
    return "covariance", np.concatenate([cov, pad], 0)


def _run(
    fn,
    what,
    P,
    Q,
    names,
    min_count,
    noise,
    ransac_threshold,
    key,
    options,
    method,
    min_angles,
    unit,
    *,
    noise_model="isotropic",
    robot_noise=None,
    allow_covariance=True,
    strict=False,
):
    traced = _checks.is_traced(P, Q)
    P, corr_p = _checks.rigid_poses(names[0], P, min_count=min_count)
    Q, corr_q = _checks.rigid_poses(names[1], Q, min_count=min_count)
    if np.shape(P) != np.shape(Q):
        raise ValueError(
            f"{names[0]} and {names[1]} must have the same shape, got {np.shape(P)} and "
            f"{np.shape(Q)}"
        )
    thr_arr = _pair_of_positive("ransac_threshold", ransac_threshold)
    robot_arr = _pair_of_positive("robot_noise", robot_noise)
    key = _DEFAULT_KEY if key is None else key
    cfg, index, eye_to_hand, robust_threshold = options
    # Plain numpy for every small argument: each eager jnp call would be a dispatch of its own.
    ones = np.ones(2)
    n = P.shape[-3]
    # A small batch runs the single-problem program per problem (jaxcal/_compile.py): its buckets.
    single = np.ndim(P) == 3 or _compile.runs_small(
        _compile.batch_size(np.shape(P), np.ndim(P) - 3)
    )
    n_pad = n if (traced or cfg.ransac) else bucket_size(n, single=single)
    # hand_eye's pose form (the one that allows covariances) models the robot poses' noise too.
    robot_side = bool(eye_to_hand) if allow_covariance else None
    kind, camera_noise = _noise_spec(
        noise, noise_model, n, n_pad, traced, allow_covariance, robot_side
    )
    # robust="auto" runs the robust=None program first (the same compiled one).
    auto = cfg.robust == "auto"
    cfg = cfg._replace(
        noise_kind=kind, robot_known=robot_arr is not None, robust=None if auto else cfg.robust
    )
    if not traced:
        P, Q = _pad(P, n_pad), _pad(Q, n_pad)
    valid = np.arange(n_pad) < n
    rest = (
        valid,
        (camera_noise, ones if robot_arr is None else robot_arr),
        ones if thr_arr is None else thr_arr,
        key,
        np.int32(index),
        np.bool_(eye_to_hand),
        np.asarray([*min_angles, robust_threshold], np.float64),
    )
    result, diag = fn(P, Q, *rest, cfg)
    if auto and not traced:
        result = _auto_resolve(fn, P, Q, rest, cfg, result)
    elif cfg.robust is None and not cfg.ransac and not auto:
        # robust=None: nothing is down-weighted (the core's screen is robust="auto"'s).
        result = dataclasses.replace(result, outliers=jnp.zeros_like(result.inliers))
    inliers, outliers = result.inliers, result.outliers
    if not traced:
        inliers, outliers = np.asarray(inliers)[..., :n], np.asarray(outliers)[..., :n]
    result = dataclasses.replace(
        result,
        method=method,
        unit=str(unit),
        inliers=inliers,
        outliers=outliers,
        input_correction=max(corr_p, corr_q),
    )
    if not traced and P.ndim == 3:
        code = int(diag.code)

        def message():
            return mo.degeneracy_message(diag, min_angles[0], min_angles[1], what)

        # Weak motions are answered by the ML form, whose covariance shows what is weak.
        answered = code == _status.WEAK and cfg.lm and not strict
        if code != _status.OK and not answered:
            hint = ""
            if code == _status.WEAK:
                hint = (
                    "; strict=False answers, with the weak direction's uncertainty"
                    if cfg.lm
                    else "; method='lm' without strict=True answers such data, with the weak "
                    "direction's uncertainty in its covariance"
                )
            raise ValueError(message() + hint)
        if answered and not np.all(np.isfinite(np.asarray(result.std)[:3])):
            raise ValueError(message() + "; not even the rotation of X is determined by these data")
        if int(result.status_code) == _status.NONFINITE:
            raise ValueError(
                f"{what}: the solution is not finite: check the data for extreme values"
            )
    return result


def _auto_resolve(fn, P, Q, rest, cfg, result):
    """``robust="auto"`` at the Python boundary (concrete data): the problems whose non-robust
    answer ``result`` has measurements beyond the cutoff (the core's screen in
    ``result.outliers``) are solved again with :data:`AUTO_LOSS` — for a batch only that subset,
    padded to a size bucket — and their answers replace the non-robust ones (where the robust solve
    succeeds); the others keep theirs unchanged, with no outliers. The robust program is compiled
    only when some problem needs it."""
    flags = np.asarray(result.outliers)
    batch = flags.shape[:-1]
    none = np.zeros_like(flags)
    if not flags.any():
        return dataclasses.replace(result, outliers=none)
    cfg = cfg._replace(robust=AUTO_LOSS)

    def accepted(r, before, k):
        """The first ``k`` robust answers that are finite and not worse in status."""
        code = np.asarray(r.status_code).reshape(-1)[:k]
        finite = np.isfinite(np.asarray(r.X)).reshape(-1, 16)[:k].all(-1)
        return finite & ((code == before) | (code == _status.OK))

    code = np.asarray(result.status_code).reshape(-1)
    if not batch:
        robust, _ = fn(P, Q, *rest, cfg)
        if bool(accepted(robust, code, 1)[0]):
            return robust
        return dataclasses.replace(result, outliers=none)
    idx = np.flatnonzero(flags.reshape(-1, flags.shape[-1]).any(-1))
    k = idx.size
    take = np.concatenate([idx, np.full(_next_bucket(k, _SUBSET_BUCKETS) - k, idx[0])])
    flat = (-1,) + np.shape(P)[-3:]
    P_k, Q_k = np.asarray(P).reshape(flat)[take], np.asarray(Q).reshape(flat)[take]
    robust, _ = fn(P_k, Q_k, *rest, cfg)
    ok = accepted(robust, code[idx], k)
    rows = idx[ok]
    result = dataclasses.replace(result, outliers=none)

    def merge(a, b):
        a = np.array(a)
        tail = a.shape[len(batch) :]
        a = a.reshape((-1,) + tail)
        a[rows] = np.asarray(b)[:k][ok]
        return jnp.asarray(a.reshape(batch + tail))

    return jax.tree_util.tree_map(merge, result, robust)


def solve_axxb(
    A,
    B,
    method: str = "lm",
    *,
    init: str = "park",
    noise=None,
    noise_model: str = "auto",
    robust: str | None = "auto",
    robust_threshold: float | None = None,
    ransac: bool = False,
    ransac_threshold=None,
    ransac_iterations: int = 128,
    key=None,
    min_angle: float = MIN_ANGLE,
    min_axis_angle: float = MIN_AXIS_ANGLE,
    strict: bool = False,
    unit: str = "",
) -> CalibrationResult:
    """Solve ``A_k X = X B_k`` for ``X`` from motion pairs.

    Args:
        A, B: ``(..., M, 4, 4)`` motions (leading dimensions are a batch, solved in one compiled
        call). method: ``"tsai"``, ``"park"``, ``"horaud"``, ``"andreff"``, ``"daniilidis"`` (closed
        forms,
            docs/handeye.md) or ``"lm"``: Gauss-Newton on SE(3) with the least-squares driver,
            one joint rotation + translation residual per motion, started from ``init``.
        init: closed form that starts ``"lm"``.
        noise: ``(sigma_rot, sigma_trans)``, standard deviations of the motion residual components
            (rad, length), or 6 of them; ``None`` estimates them from the residuals by
            ``noise_model`` (``"auto"``, ``"isotropic"``, ``"per_axis"``, ``"full"``: as
            :func:`hand_eye`'s, on the motion residual's components).
        robust, robust_threshold: loss on each motion's 6-residual (``"lm"`` only): ``"auto"``
            (default) as :func:`hand_eye`'s, per motion (solved without a loss; re-solved with the
            Cauchy loss only where a motion's standardized residual is beyond the 99.999 % point of
            chi-square with 6 dof, ``r.outliers`` the motions left with weight < 0.5; traced:
            the non-robust answer, ``r.outliers`` the motions beyond the cutoff), ``"huber"``,
            ``"cauchy"`` or ``None``; the threshold is in whitened units (default from a median
            scale).
        ransac: reject outlier motions by minimal samples of 2 motions with non-parallel axes, then
            refit; ``ransac_threshold=(rotation_rad, translation)`` sets the inlier test (default:
            3.5 sigma from medians); ``key`` seeds the samples (default ``PRNGKey(0)``).
        min_angle: motions rotating less (rad) are left out of the closed forms (counted in
            ``num_rejected``); ``min_axis_angle``: below this spread of the rotation axes the
            motions are *weak*: the translation of ``X`` along their common axis is poorly
            determined (the rest is not). ``"lm"`` answers with status ``WEAK`` (its message names
            the direction and its 1-sigma; the covariance is large or infinite there); closed forms
            and ``strict=True`` refuse such data.
        unit: length unit for ``summary()``.

    Returns:
        :class:`CalibrationResult` with ``X`` ``(4, 4)`` and, for ``"lm"``, the 6x6 covariance of
        ``X``'s right tangent (closed forms report NaN covariance). The covariance treats motions as
        independent; for all pairs of one pose set prefer :func:`hand_eye`.

    Raises:
        ValueError: bad input; eagerly for a single problem also fewer than 2 motions, near-zero
        rotations only, nearly parallel axes where not even the rotation of ``X`` is determined, or
        (closed forms, ``strict=True``) nearly parallel axes at all (inside ``jit``/``vmap`` and for
        batches those become ``status``).
    """
    options = _config(
        method,
        init,
        "eye_in_hand",
        "all",
        robust,
        robust_threshold,
        ransac,
        ransac_iterations,
        ransac_threshold is not None,
        min_angle,
        min_axis_angle,
        noise is not None,
        unit,
        cf.METHODS,
    )
    if ransac and np.shape(A)[-3:-2] and np.shape(A)[-3] < 2:
        raise ValueError("solve_axxb: ransac needs at least 2 motions")
    return _run(
        _axxb_jit,
        "solve_axxb",
        A,
        B,
        ("A", "B"),
        1,
        noise,
        ransac_threshold,
        key,
        options,
        method,
        (float(min_angle), float(min_axis_angle)),
        unit,
        noise_model=noise_model,
        allow_covariance=False,
        strict=strict,
    )


def hand_eye(
    T_base_gripper,
    T_cam_target=None,
    setup: str = "eye_in_hand",
    method: str = "lm",
    pairs: str = "all",
    *,
    init: str = "linear",
    noise=None,
    noise_model: str = "auto",
    robot_noise=None,
    robust: str | None = "auto",
    robust_threshold: float | None = None,
    ransac: bool = False,
    ransac_threshold=None,
    ransac_iterations: int = 128,
    key=None,
    min_angle: float = MIN_ANGLE,
    min_axis_angle: float = MIN_AXIS_ANGLE,
    strict: bool = False,
    unit: str = "",
    pixels=None,
    mask=None,
    points=None,
    camera=None,
    refine_intrinsics: bool = False,
    fixed=(),
) -> CalibrationResult:
    """Hand-eye calibration from absolute poses (or, with ``pixels``, from the target's corners).

    Args:
        T_base_gripper: ``(..., N, 4, 4)`` robot poses (forward kinematics), ``N >= 3``.
        T_cam_target: ``(..., N, 4, 4)`` sensor poses of the target, same stations.
        setup: ``"eye_in_hand"`` (camera on the gripper: ``X = T_gripper_cam``) or ``"eye_to_hand"``
            (camera fixed, target on the gripper: ``X = T_base_cam``).
        method: a closed form on the motion pairs (``"tsai"``, ``"park"``, ``"horaud"``,
            ``"andreff"``, ``"daniilidis"``) or ``"lm"``: maximum likelihood in the absolute-pose
            form, unknowns ``X`` and the fixed target pose, one residual per pose between measured
            and predicted ``T_cam_target`` weighted by the sensor noise, started from ``init``.
        pairs: motions for the closed forms: ``"all"`` pairs ``i < j`` or ``"consecutive"``; pairs
            rotating less than ``min_angle`` are skipped (counted in ``num_rejected`` for closed
            forms).
        init: start of ``"lm"``: ``"linear"`` (default: Andreff's rotation over all pairs in O(N) by
            its Kronecker factorisation, then both translations by linear least squares in the
            absolute-pose form; the data are screened on the N-1 motions from the first pose) or a
            closed-form name (run on ``pairs``).
        noise: known sensor noise of ``T_cam_target`` in the camera frame (``R <- Exp(e_R) R``,
            ``t <- t + e_t``; rad and length): ``(sigma_rot, sigma_trans)``, 6 standard deviations
            ``[rotation, translation]``, or a ``(6, 6)`` / ``(N, 6, 6)`` covariance (e.g. per pose
            from PnP). ``None`` estimates it by ``noise_model`` and scales the covariance by
            ``s^2``.
        noise_model: the estimated noise (``method="lm"``): ``"auto"`` (default: isotropic unless
            Bartlett's test on the residuals rejects equal per-axis variances, then per axis; from
            50 poses on also a full 6x6 covariance where the components are correlated;
            eye-to-hand from 12 poses on ``"robot"``), ``"isotropic"``, ``"per_axis"``,
            ``"full"``, ``"robot"`` (the camera's per-axis variances and the robot poses' rotation
            noise estimated jointly, each pose whitened by its own covariance; docs/handeye.md,
            'Noise models').
        robot_noise: ``(sigma_rot, sigma_trans)`` of ``T_base_gripper`` (``R Exp(e)``, ``t + e``):
            the robot poses' noise enters each pose's covariance to first order (errors in
            variables, marginalised), the camera's per-axis noise estimated unless ``noise``.
        robust: loss per pose (``"lm"``; IRLS on the driver). ``"auto"`` (default): solve without
            a loss, then screen each pose: its residual in the target frame (whitened, with per-pose
            covariances), each component centred on its median and scaled by its robust scale,
            then studentized against the other poses that test keeps (Student's t as a normal
            score); squared norm against
            :data:`AUTO_CUTOFF` = 33.1, the 99.999 % point of chi-square with 6 dof
            (residuals below 1e-7 rad and 1e-7 times the data's length scale never count). With
            no pose beyond it the non-robust answer is returned unchanged; otherwise the problem
            (in a batch: only the flagged problems) is solved again with the Cauchy loss, as
            ``robust="cauchy"`` would, and ``r.outliers`` marks the poses left with an IRLS weight
            below 0.5 (``summary()`` lists them; ``num_rejected`` counts those below 0.1). Under
            ``jit``/``vmap``/``grad`` (traced data) the choice cannot be made per problem without
            running both solves: the default keeps the non-robust answer there, ``r.outliers``
            marking the poses beyond the cutoff. Closed forms and ``ransac=True``: no loss.
            ``"huber"``/``"cauchy"``: that loss always; ``None``: none (``r.outliers`` all False).
        robust_threshold: the explicit loss's threshold in whitened units (default: the standard
            constant times a median scale).
        ransac, ransac_threshold, ransac_iterations, key: outlier poses by minimal samples (3
            poses, 2 motions with non-parallel axes), inlier test in rotation and translation,
            consensus refit; the mask is ``inliers`` (``outliers`` its complement).
        unit: length unit for ``summary()``.
        pixels, mask, points, camera, refine_intrinsics, fixed: instead of ``T_cam_target``, the
            target corners seen at each station (``(N, P, 2)`` pixels, ``(N, P)`` mask, ``(P, 3)``
            target points, a :class:`jaxcal.vision.Camera`): maximum likelihood over the
            reprojection error (:func:`jaxcal.vision.reprojection_hand_eye`, whose result is
            returned; ``r.Y`` the target pose, ``r.rms_px``), optionally refining the intrinsics
            except the names in ``fixed`` (e.g. ``("k3",)``); ``robust="auto"`` means no loss
            there (``"huber"``/``"cauchy"`` per corner).

    Gradients: ``jax.grad`` through the result is the exact derivative of this call (implicit
    function theorem through both driver solves, the estimated noise included), except for discrete
    choices, held fixed: RANSAC's inlier set, poses screened out, robust IRLS weights.

    Returns:
        :class:`CalibrationResult`; for ``"lm"``, ``covariance`` is the 6x6 marginal of ``X``,
        ``residual_rms_*`` are over the poses, ``num_used``/``num_rejected`` count poses.

    Raises:
        ValueError: as :func:`solve_axxb`.
    """
    if pixels is not None:
        if T_cam_target is not None:
            raise ValueError(
                "hand_eye: give either T_cam_target (poses) or pixels (corners), not both"
            )
        if method != "lm" or ransac:
            raise ValueError(
                "hand_eye(pixels=...): the reprojection form is maximum likelihood "
                "(method='lm'); use robust= for outliers"
            )
        if points is None or camera is None:
            raise ValueError("hand_eye(pixels=...) needs points= (target points) and camera=")
        from ..vision import reprojection_hand_eye

        if mask is None:
            mask = np.isfinite(np.asarray(pixels)).all(-1)
        return reprojection_hand_eye(
            T_base_gripper,
            pixels,
            mask,
            points,
            camera,
            setup=setup,
            refine_intrinsics=refine_intrinsics,
            robust=None if robust == "auto" else robust,
            robust_threshold=robust_threshold,
            unit=unit,
            fixed=tuple(fixed),
        )
    if T_cam_target is None:
        raise ValueError(
            "hand_eye: T_cam_target is required (or pixels=, points=, camera= for corners)"
        )
    options = _config(
        method,
        init,
        setup,
        pairs,
        robust,
        robust_threshold,
        ransac,
        ransac_iterations,
        ransac_threshold is not None,
        min_angle,
        min_axis_angle,
        noise is not None,
        unit,
        ("linear",) + cf.METHODS,
    )
    return _run(
        _hand_eye_jit,
        "hand_eye",
        T_base_gripper,
        T_cam_target,
        ("T_base_gripper", "T_cam_target"),
        3,
        noise,
        ransac_threshold,
        key,
        options,
        method,
        (float(min_angle), float(min_axis_angle)),
        unit,
        noise_model=noise_model,
        robot_noise=robot_noise,
        strict=strict,
    )
