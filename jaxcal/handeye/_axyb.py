"""Robot-world / hand-eye calibration ``A_i X = Y B_i`` (docs/handeye.md, 'AX = YB').

``solve_axyb`` solves the bare equation from absolute poses (no motion pairs, so every measurement
is used once and the covariance is honest); ``robot_world_hand_eye`` maps the usual robot + camera +
calibration-target cell onto it.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .. import _checks, _compile
from ..lie import _se3 as se3
from ..solve import _status
from . import _axxb_pose as pose_form, _axyb_closed as closed, _axyb_refine as rf

__all__ = ["solve_axyb", "robot_world_hand_eye"]

METHODS = ("shah", "li", "lm")
INITS = ("shah", "li")
_CLOSED = {"shah": closed.shah, "li": closed.li}


def axyb_residual(x, data):
    """Predicted minus measured ``B_i = Y^-1 A_i X`` (``(N, 6)``, unweighted), the rotation part in
    the sensor's frame (``R_B Log(R_B^T R_pred) = Log(R_pred R_B^T)``, as the pose form's)."""
    A, B = data[0], data[1]
    X, Y = x[0].T, x[1].T
    r = rf.pose_residual(se3.inverse(Y) @ A @ X, B)
    return jnp.concatenate([jnp.einsum("nij,nj->ni", B[:, :3, :3], r[:, :3]), r[:, 3:]], -1)


# x = (X, Y) in the driver's order; the hand-eye pose form orders its unknowns the other way round.
_SWAP = np.r_[6:12, 0:6]


def axyb_normal_equations(x, data, w):
    """Closed-form ``(r, H, g)`` of :func:`axyb_residual` for the driver: ``B_i ~ Y^-1 A_i X`` is
    the hand-eye pose form ``C_i ~ X'^-1 G_i^-1 Y'`` with ``X' = Y``, ``G_i = A_i^-1``, ``Y' = X``
    and the residual's sign flipped (``H`` and ``g`` unchanged by it); ``data[2]`` is
    ``pose_form.pack(inv(A), B)``."""
    r, H, g = pose_form.normal_equations(x[1].T, x[0].T, data[2], w)
    return -r, H[_SWAP][:, _SWAP], g[_SWAP]


def _core(A, B, init_X, init_Y, noise, method, init, max_steps, noise_model):
    data = (A, B, pose_form.pack(se3.inverse(A), B))
    floor_t = rf.translation_floor(A, B)
    if method != "lm":
        x0 = _CLOSED[method](A, B)
    elif init_X is None:
        x0 = _CLOSED[init](A, B)
    else:
        x0 = (init_X, init_Y)
    x, cov, std, rank, cond, s2, steps, code, r_raw = rf.fit(
        axyb_residual,
        x0,
        data,
        noise,
        floor_t,
        max_steps,
        method == "lm",
        recentre=0 if init_X is None else 1,  # a closed-form start needs no re-centring solve
        normal_equations=axyb_normal_equations,
        noise_model=noise_model,
    )
    spread = jnp.minimum(rf.axis_spread(A), rf.axis_spread(B))
    code = jnp.where(spread < rf.AXIS_SPREAD_TOL, _status.DEGENERATE, code)
    code = rf.finite_code(code, A, B, *x)
    return rf.result(x, cov, std, r_raw, rank, cond, s2, steps, code, method, unit="")


def _run(arrays, noise, method, init, max_steps, n_lead, noise_model):
    # The unit label is set outside: a new one compiles nothing.
    def one(A, B, *init_xy):
        ix, iy = init_xy if init_xy else (None, None)
        return _core(A, B, ix, iy, noise, method, init, max_steps, noise_model)

    return rf.batched(one, arrays, n_lead)


# One problem or a few compile with XLA's quick options (jaxcal/_compile.py).
_run = _compile.jit_by_size(
    _run,
    lambda arrays, *rest: _compile.batch_size(arrays[0].shape, rest[4]),
    static_argnames=("method", "init", "max_steps", "n_lead", "noise_model"),
    batch_args=(0,),
    one_problem=rf.one_problem(5),
    name="jaxcal.handeye._axyb._run",
)


def _solve(
    A, B, method, noise, init, max_steps, unit, what, names, unknowns=("X", "Y"), noise_model="auto"
):
    if method not in METHODS:
        raise ValueError(f"{what}: method must be one of {METHODS}, got {method!r}")
    init_X = init_Y = None
    # 0 steps would leave the driver without a linearisation (rank 0, a false "rank deficient")
    max_steps = _checks.check_int(f"{what}: max_steps", max_steps, 1)
    if isinstance(init, str):
        if init not in INITS:
            raise ValueError(
                f"{what}: init must be one of {INITS} or a pair of 4x4 poses (X, Y), got {init!r}"
            )
    else:
        try:
            init_X, init_Y = init
        except (TypeError, ValueError):
            raise ValueError(
                f"{what}: init must be one of {INITS} or a pair of 4x4 poses (X, Y)"
            ) from None
    eager = not _checks.is_traced(A, B, noise, init_X, init_Y)
    correction = 0.0
    if eager:
        (A, B), n_lead, correction = rf.check_stack(((names[0], A), (names[1], B)), min_count=3)
        if init_X is not None:
            _checks.check_poses("initial X", init_X)
            _checks.check_poses("initial Y", init_Y)
    else:
        A, B = _checks.snap_traced(A), _checks.snap_traced(B)  # as check_stack snaps eagerly
        n_lead = A.ndim - 3
    noise = rf.check_noise(noise)
    if init_X is not None:
        lead = A.shape[:-3]
        init_X = jnp.broadcast_to(jnp.asarray(init_X, A.dtype), (*lead, 4, 4))
        init_Y = jnp.broadcast_to(jnp.asarray(init_Y, A.dtype), (*lead, 4, 4))
    arrays = (A, B) if init_X is None else (A, B, init_X, init_Y)
    model = rf.noise_model_option(noise_model, A.shape[-3], estimated=noise is None)
    res = _run(arrays, noise, method, init if init_X is None else "", max_steps, n_lead, model)
    res = dataclasses.replace(res, unit=unit, input_correction=correction)
    if eager and n_lead == 0:
        _raise_for(res, what, names, unknowns)
    return res


def _raise_for(res, what, names, unknowns):
    code = int(res.status_code)
    if code == _status.DEGENERATE:
        raise ValueError(
            f"{what}: degenerate data: the motions of {names[0]} (and of {names[1]}) "
            f"relative to the first "
            "pose rotate about a single axis, or not at all, so X and Y are not "
            "determined. Record poses "
            "whose relative rotations are about at least two different axes (large angles help)."
        )
    if code == _status.RANK_DEFICIENT:
        raise ValueError(
            f"{what}: rank deficient: J^T J has rank {int(res.rank)} of 12; not "
            f"determined by the data: "
            f"{rf.undetermined_names(res.std, unknowns)}. Add poses with rotations about "
            f"other axes."
        )
    if code == _status.NONFINITE:
        raise ValueError(f"{what}: {_status.message(code)}")


def solve_axyb(
    A,
    B,
    method: str = "lm",
    *,
    noise=None,
    noise_model: str = "auto",
    init="shah",
    max_steps: int = 64,
    unit: str = "",
):
    """Solve ``A_i X = Y B_i`` for the rigid transforms ``X`` and ``Y``.

    Args:
        A, B: ``(..., N, 4, 4)`` poses, ``N >= 3``; leading dimensions are a batch of independent
            problems solved in one compiled call.
        method: ``"shah"`` (Shah 2013, Kronecker product + SVD, then translations by least squares),
            ``"li"`` (Li, Wang, Wu 2010, joint Kronecker least squares -- depends on the length unit
            and needs non-zero translations), or ``"lm"``: joint Levenberg-Marquardt over ``(X, Y)``
            on SE(3) x SE(3) from a closed-form start. The closed forms match OpenCV's
            ``calibrateRobotWorldHandEye`` (see :func:`robot_world_hand_eye` for its frame names).
        noise: ``(sigma_rotation_rad, sigma_translation)``: the standard deviation per component of
        the
            noise on ``B`` (``R Exp(d)``, ``t + d_t``). It weighs the residuals and makes the
            covariance ``(J^T J)^-1``. Without it both are estimated from the residuals and the
            covariance is ``s^2 (J^T J)^-1`` (``s^2`` near 1 then).
        noise_model: estimated noise of ``B`` (camera frame): ``"auto"``, ``"isotropic"``,
            ``"per_axis"`` or ``"full"``, as :func:`jaxcal.hand_eye`'s.
        init: start of ``"lm"``: ``"shah"``, ``"li"`` or a pair ``(X0, Y0)``.
        max_steps: optimiser steps per stage (>= 1). ``unit``: length unit for reports.

    Returns:
        :class:`CalibrationResult` with ``X``, ``Y`` and the ``12 x 12`` covariance ``[X, Y]`` of
        the right-perturbation tangents ``[rotation, translation]``. The residual RMS compare the
        predicted ``Y^-1 A_i X`` with ``B_i``.

    ``rank`` and ``condition`` are those of ``J^T J`` scaled to unit diagonal (independent of the
    length unit and of the rotation/translation weighting).

    The measurements need relative rotations (``A_0^-1 A_i``) about at least two different axes. An
    eager call on one problem raises ``ValueError`` for degenerate, rank-deficient or non-finite
    data; under ``jit``/``vmap`` and for batches the ``status`` says so instead.

    Differentiable with respect to ``A`` and ``B`` through the solution (implicit function theorem,
    ``jaxcal.least_squares``): the exact derivative of the estimate, with ``noise`` given or
    estimated (the driver differentiates through the noise estimate too).
    """
    return _solve(
        A,
        B,
        method,
        noise,
        init,
        max_steps,
        unit,
        "solve_axyb",
        ("A", "B"),
        ("X", "Y"),
        noise_model,
    )


def robot_world_hand_eye(
    T_base_gripper,
    T_cam_world,
    *,
    setup: str = "eye_in_hand",
    method: str = "lm",
    noise=None,
    noise_model: str = "auto",
    init="shah",
    max_steps: int = 64,
    unit: str = "",
):
    """Robot-world / hand-eye calibration of a robot, a camera and a calibration target ("world").

    ``setup="eye_in_hand"`` (camera on the gripper, target fixed): returns ``X = T_gripper_cam`` and
    ``Y = T_base_world`` with ``T_base_gripper_i X = Y T_world_cam_i``. ``"eye_to_hand"`` (camera
    fixed, target on the gripper): ``inv(T_base_gripper)`` takes the place of ``T_base_gripper``
    (docs/handeye.md), so ``X = T_base_cam`` and ``Y = T_gripper_world``.

    ``T_cam_world`` is the target pose the camera measures (OpenCV's ``R_world2cam, t_world2cam``).
    The equation is solved as ``T_gripper_base_i Y = X T_cam_world_i`` -- OpenCV's ``A X = Z B``
    with ``A = T_cam_world``, ``X = T_world_base``, ``Z = T_cam_gripper``, ``B = T_gripper_base`` up
    to inversion -- so the LM residual compares predicted and measured ``T_cam_world`` and is the
    maximum-likelihood one for camera noise ``noise = (sigma_rotation_rad, sigma_translation)``.
    Other arguments as in :func:`solve_axyb`; the covariance is ``12 x 12``, ``X`` first.
    """
    if setup not in ("eye_in_hand", "eye_to_hand"):
        raise ValueError(
            f"robot_world_hand_eye: setup must be 'eye_in_hand' or 'eye_to_hand', got {setup!r}"
        )
    names = ("T_base_gripper", "T_cam_world")
    correction = 0.0
    if not _checks.is_traced(T_base_gripper, T_cam_world):
        (T_base_gripper, T_cam_world), _, correction = rf.check_stack(
            ((names[0], T_base_gripper), (names[1], T_cam_world)), 3
        )
    else:  # snapped before the inversion below, as check_stack snaps eagerly
        T_base_gripper = _checks.snap_traced(T_base_gripper)
    G = jnp.asarray(T_base_gripper)
    if setup == "eye_to_hand":
        G = se3.inverse(G)
    if not isinstance(init, str):
        init = (init[1], init[0])
    r = _solve(
        se3.inverse(G),
        T_cam_world,
        method,
        noise,
        init,
        max_steps,
        unit,
        "robot_world_hand_eye",
        names,
        ("Y", "X"),
        noise_model,
    )
    perm = np.r_[6:12, 0:6]
    r = dataclasses.replace(r, input_correction=correction)
    return eqx.tree_at(
        lambda t: (t.X, t.Y, t.covariance, t.std),
        r,
        (r.Y, r.X, r.covariance[..., perm, :][..., :, perm], r.std[..., perm]),
    )
