"""Multi-robot cell calibration ``A_i X B_i = Y C_i Z`` (docs/handeye.md, 'AXB = YCZ').

Two robots: a sensor on robot 1 sees a tool or marker on robot 2.
``A_i = T_base1_flange1`` and ``C_i = T_base2_flange2`` (forward kinematics), ``B_i =
T_sensor_marker`` (the sensor's measurement); unknowns ``X = T_flange1_sensor``, ``Y =
T_base1_base2``, ``Z = T_flange2_marker``. Both sides are ``T_base1_marker``.

Identifiability (what the data must contain; checked by :func:`solve_axbycz`):

- **Both robots must move.** If ``A`` never changes, only ``Z`` and ``Y^-1 A X`` are determined (X
and
  Y trade off along a 6-dof family); if ``C`` never changes, only ``X`` and ``Y C Z`` are. If ``C``
  and ``B`` never change, every measurement repeats one configuration and nothing is determined.
  These cases are refused with a ``ValueError`` naming the static robot (``status`` "degenerate"
  under ``jit``).
- Beyond that, each robot must rotate about at least two different axes. Checked numerically on
  exact data (30 measurements, ``J^T J`` rank at the truth): robot 1 rotating about one axis only
  leaves ``X``'s translation along that axis trading off against ``Y`` (rank 17); robot 1 only
  translating leaves ``t_X`` and ``t_Y`` inseparable (rank 15); robot 2 about one axis leaves
  ``Z``'s translation along it (rank 17). The rotations stay determined in all these cases. General
  data where both robots move through rich orientations have full rank 18 (no gauge freedom). The
  check is numerical: ``J^T J`` (scaled to unit diagonal) at the solution must have full rank; the
  coordinates it cannot determine are named in the error (``inf`` in ``std``, status "rank
  deficient" under ``jit``).
- The initialisations have their own minimum: the linear Kronecker form needs >= 10 measurements;
  the held-still groups need >= 3 measurements with ``A`` fixed and >= 3 with ``C`` fixed.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from .. import _checks, _compile
from ..lie import _se3 as se3
from ..solve import _status
from . import _axbycz_init as ini, _axyb as axyb, _axyb_closed as closed, _axyb_refine as rf

__all__ = ["solve_axbycz"]

METHODS = ("lm", "two_step", "kronecker")
INITS = ("auto", "groups", "kronecker")
UNKNOWNS = ("X", "Y", "Z")


def axbycz_residual(x, data):
    """Predicted minus measured ``B_i = X^-1 A_i^-1 Y C_i Z`` (``(N, 6)``, unweighted)."""
    A, B, C = data
    return rf.pose_residual(ini.predicted_B(A, C, tuple(p.T for p in x)), B)


def _start(A, B, C, init, tol):
    """Closed-form start and whether it is usable (static choice where the size decides)."""
    n = A.shape[0]
    if init == "kronecker":
        return ini.kronecker(A, B, C), jnp.array(n >= ini.MIN_KRONECKER)
    xg, ok_g = ini.groups(A, B, C, tol)
    if init == "groups" or n < ini.MIN_KRONECKER:
        return xg, ok_g
    xk = ini.kronecker(A, B, C)
    use_g = ok_g & (ini.cost(A, B, C, xg) <= ini.cost(A, B, C, xk))
    return tuple(jnp.where(use_g, g, k) for g, k in zip(xg, xk, strict=True)), jnp.array(True)


def _two_step(A, B, C, noise, tol, max_steps):
    """Each held-still group solved as its own AX=YB problem (joint LM there), then ``Y``."""
    mask_c, ref_c, n_c = ini.held_still(C, tol)
    mask_a, ref_a, n_a = ini.held_still(A, tol)
    floor_t = rf.translation_floor(A, B, C)
    Ai = se3.inverse(A)
    # C fixed: A_j^-1 V = X B_j (V = Y C_0 Z); A fixed: C_j Z = W B_j (W = Y^-1 A_0 X). Both keep
    # the noisy B on the measured side, so each sub-problem's residual is its maximum-likelihood
    # one.
    sub1 = closed.shah(Ai, B, mask_c.astype(A.dtype))
    sub2 = closed.shah(C, B, mask_a.astype(A.dtype))
    (V, X), _ = _refined(axyb.axyb_residual, sub1, (Ai, B), noise, floor_t, max_steps, mask_c)
    (Z, W), _ = _refined(axyb.axyb_residual, sub2, (C, B), noise, floor_t, max_steps, mask_a)
    Y1 = A[ref_a] @ X @ se3.inverse(W)
    Y2 = V @ se3.inverse(Z) @ se3.inverse(C[ref_c])
    use1 = ini.cost(A, B, C, (X, Y1, Z)) <= ini.cost(A, B, C, (X, Y2, Z))
    Y = jnp.where(use1, Y1, Y2)
    return (X, Y, Z), (n_a >= ini.MIN_GROUP) & (n_c >= ini.MIN_GROUP)


def _refined(residual_fn, x0, data, noise, floor_t, max_steps, mask):
    sol = rf.refine(residual_fn, x0, data, noise, floor_t, max_steps, mask.astype(x0[0].dtype))
    return tuple(sol.x), sol.num_steps


def _core(A, B, C, init_xyz, noise, method, init, tol, max_steps):
    n = A.shape[0]
    data = (A, B, C)
    floor_t = rf.translation_floor(A, B, C)
    _, _, n_a = ini.held_still(A, tol)
    _, _, n_c = ini.held_still(C, tol)
    static = (n_a == n) | (n_c == n)
    if method == "two_step":
        x, usable = _two_step(A, B, C, noise, tol, max_steps)
    elif method == "kronecker":
        x, usable = ini.kronecker(A, B, C), jnp.array(True)
    elif init_xyz is not None:
        x, usable = init_xyz, jnp.array(True)
    else:
        x, usable = _start(A, B, C, init, tol)
    x, cov, std, rank, cond, s2, steps, code, r_raw = rf.fit(
        axbycz_residual, x, data, noise, floor_t, max_steps, method == "lm"
    )
    code = jnp.where(usable, code, _status.TOO_FEW)
    code = jnp.where(static, _status.DEGENERATE, code)
    code = rf.finite_code(code, A, B, C, *x)
    return rf.result(x, cov, std, r_raw, rank, cond, s2, steps, code, method, unit="")


def _run(arrays, noise, method, init, tol, max_steps, n_lead):
    # tol a run-time array and the unit label set outside: neither compiles a new program.
    def one(A, B, C, *init_xyz):
        return _core(A, B, C, init_xyz or None, noise, method, init, tol, max_steps)

    return rf.batched(one, arrays, n_lead)


# One problem or a few compile with XLA's quick options (jaxcal/_compile.py).
_run = _compile.jit_by_size(
    _run,
    lambda arrays, *rest: _compile.batch_size(arrays[0].shape, rest[5]),
    static_argnames=("method", "init", "max_steps", "n_lead"),
    batch_args=(0,),
    one_problem=rf.one_problem(6),
    name="jaxcal.handeye._axbycz._run",
)


def solve_axbycz(
    A,
    B,
    C,
    method: str = "lm",
    *,
    init="auto",
    noise=None,
    still_tol: float = 1e-9,
    max_steps: int = 64,
    unit: str = "",
):
    """Solve ``A_i X B_i = Y C_i Z`` for ``X``, ``Y`` and ``Z`` (see the module notes on which data
    determine them).

    Args:
        A, B, C: ``(..., N, 4, 4)`` poses; leading dimensions are a batch solved in one compiled
        call.
            ``B`` is the sensor measurement the residual compares with its prediction
            ``X^-1 A_i^-1 Y C_i Z``: rotation ``Log(R_B^T R_pred)`` and translation difference.
        method: ``"lm"``: joint least squares over ``(X, Y, Z)`` on SE(3)^3 from ``init``;
            ``"two_step"``: the held-still groups solved as two separate AX=YB problems (each
            refined), then ``Y`` -- the classic 2-step baseline; ``"kronecker"``: the linear closed
            form alone.
        init: start of ``"lm"``: ``"auto"`` (the held-still groups when the data have them and they
        fit
            better, else the Kronecker form), ``"groups"``, ``"kronecker"``, or a triple of 4x4
            poses ``(X0, Y0, Z0)``.
        noise: ``(sigma_rotation_rad, sigma_translation)`` per component of the noise on ``B``;
            without it both are estimated from the residuals.
        still_tol: two poses count as the same robot pose (a robot held still) when their rotation
            entries and their translations relative to the largest translation agree within this.
        max_steps: optimiser steps per stage (>= 1). ``unit``: length unit for reports.

    Returns:
        :class:`CalibrationResult` with ``X``, ``Y``, ``Z`` and the ``18 x 18`` covariance ``[X, Y,
        Z]``.

    Eagerly on one problem, unidentifiable data (a robot that never moves, rank-deficient ``J^T J``)
    and data no initialisation can start from raise ``ValueError``; under ``jit``/``vmap`` and for
    batches the ``status`` says so instead. Rank, condition and differentiability as in
    :func:`jaxcal.solve_axyb` (exact derivatives with ``noise`` given).
    """
    what = "solve_axbycz"
    if method not in METHODS:
        raise ValueError(f"{what}: method must be one of {METHODS}, got {method!r}")
    max_steps = _checks.check_int(f"{what}: max_steps", max_steps, 1)  # as solve_axyb
    _checks.check_positive(f"{what}: still_tol", still_tol, allow_zero=True)
    init_xyz = None
    if isinstance(init, str):
        if init not in INITS:
            raise ValueError(
                f"{what}: init must be one of {INITS} or a triple of 4x4 poses, got {init!r}"
            )
    else:
        try:
            init_xyz = tuple(init)
            if len(init_xyz) != 3:
                raise ValueError
        except (TypeError, ValueError):
            raise ValueError(
                f"{what}: init must be one of {INITS} or a triple of 4x4 poses (X, Y, Z)"
            ) from None
    eager = not _checks.is_traced(A, B, C, noise, init_xyz)
    correction = 0.0
    if eager:
        (A, B, C), n_lead, correction = rf.check_stack((("A", A), ("B", B), ("C", C)), min_count=3)
        n = A.shape[-3]
        if init_xyz is not None:
            for name, T in zip(UNKNOWNS, init_xyz, strict=True):
                _checks.check_poses(f"initial {name}", T)
        if method == "kronecker" or (init == "kronecker" and init_xyz is None and method == "lm"):
            if n < ini.MIN_KRONECKER:
                raise ValueError(
                    f"{what}: the Kronecker linear form needs at least "
                    f"{ini.MIN_KRONECKER} measurements, got {n}"
                )
    else:
        A, B, C = (_checks.snap_traced(T) for T in (A, B, C))  # as check_stack snaps eagerly
        n_lead = A.ndim - 3
    noise = rf.check_noise(noise)
    arrays = (A, B, C)
    if init_xyz is not None and method == "lm":
        lead = A.shape[:-3]
        arrays += tuple(jnp.broadcast_to(jnp.asarray(T, A.dtype), (*lead, 4, 4)) for T in init_xyz)
    tol = np.asarray(float(still_tol), np.float64)
    # The triple travels in ``arrays``; ``init`` is a static (hashable) argument of the run.
    res = _run(arrays, noise, method, init if init_xyz is None else "", tol, max_steps, n_lead)
    res = dataclasses.replace(res, unit=unit, input_correction=correction)
    if eager and n_lead == 0:
        _raise_for(res, A, B, C, float(still_tol), method)
    return res


def _raise_for(res, A, B, C, tol, method):
    what = "solve_axbycz"
    code = int(res.status_code)
    if code == _status.DEGENERATE:
        n = A.shape[0]
        still = {k: int(ini.held_still(T, tol)[2]) == n for k, T in (("A", A), ("B", B), ("C", C))}
        if still["C"] and still["B"]:
            why = (
                "C and B never change (robot 2 never moves and the sensor always sees "
                "the same pose): every "
                "measurement repeats one configuration, so X, Y and Z are not identifiable"
            )
        elif still["A"] and still["C"]:
            why = "A and C never change (neither robot moves): X, Y and Z are not identifiable"
        elif still["C"]:
            why = (
                "C never changes (robot 2 never moves): only X and Y C Z are "
                "identifiable, Y and Z cannot "
                "be separated"
            )
        else:
            why = (
                "A never changes (robot 1 never moves): only Z and Y^-1 A X are "
                "identifiable, X and Y "
                "cannot be separated"
            )
        raise ValueError(
            f"{what}: degenerate data: {why}. Record measurements where both robots move, "
            f"e.g. a group with "
            "robot 1 held still and a group with robot 2 held still, each rotating about "
            "several axes."
        )
    if code == _status.TOO_FEW:
        need = (
            "at least 3 measurements with A held fixed and 3 with C held fixed"
            if method == "two_step"
            else f"at least {ini.MIN_KRONECKER} measurements for the Kronecker linear form, or "
            f"groups of at "
            "least 3 measurements with A held fixed and with C held fixed"
        )
        raise ValueError(
            f"{what}: no closed-form start: the data need {need}; or pass init=(X0, Y0, Z0)"
        )
    if code == _status.RANK_DEFICIENT:
        raise ValueError(
            f"{what}: rank deficient: J^T J has rank {int(res.rank)} of 18; not "
            f"determined by the data: "
            f"{rf.undetermined_names(res.std, UNKNOWNS)}. Add measurements where each "
            f"robot rotates "
            "about several axes."
        )
    if code == _status.NONFINITE:
        raise ValueError(f"{what}: {_status.message(code)}")
