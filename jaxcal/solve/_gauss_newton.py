"""Gauss-Newton and Levenberg-Marquardt as optimistix least-squares solvers, lean enough for vmap.

optimistix's stock ``GaussNewton``/``LevenbergMarquardt`` build a lineax operator from
``jax.linearize`` and run a generic descent/search pair each step; for the small problems of
calibration (p <= a few dozen unknowns) batched over thousands of problems that machinery, not the
arithmetic, dominates (measured: ~90 us per problem and step for a 20-pose hand-eye problem). These
solvers keep optimistix's iteration, termination protocol and ``ImplicitAdjoint`` (they are
``optx.AbstractLeastSquaresSolver`` run by ``optx.least_squares``) but take each step from the
normal equations ``J^T J d = -J^T r`` built from the dense Jacobian (``jax.jacfwd`` of the residual,
so a residual that carries a closed-form ``custom_jvp`` makes it cheap), solved by a column-scaled
Cholesky factorisation in plain jnp (no batched LAPACK: see :mod:`jaxcal._linalg`).

Convergence is declared when the model decrease predicted for the step just taken, or for the next
one (which is then taken without a confirming evaluation), ``-g^T d - d^T H d / 2``, falls below
``rtol * cost + atol`` (``rtol = 1e-12``: the remaining error is then ~1e-6 of the standard
deviations or less, and the test stays above the cost's own round-off, ~``m eps cost``, where at
1e-14 the last steps' accept/reject was decided by rounding and the answer jumped between
neighbouring data sets, which finite-difference checks of the implicit gradients cannot take;
Gauss-Newton converges quadratically only
for small residuals at the optimum, linearly otherwise, at a rate set by the residual curvature,
which is small for calibration data), or when a step the model expected to gain almost nothing
fails to lower the cost (the round-off floor of exact data).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Int

from .. import _linalg as la


def _normal_equations(fn, normal_fn, y, args):
    """``(r, H, g, cost, kept)`` at ``y``: from ``normal_fn(y, args) -> (r, H, g[, kept])`` when
    given, else by forward mode through ``fn`` (``kept`` is ``None`` then)."""
    if normal_fn is not None:
        r, H, g, *kept = normal_fn(y, args)
        r = r.ravel()
        return r, H, g, 0.5 * jnp.sum(r * r), (kept[0] if kept else None)
    else:

        def residual(y):
            r, _ = fn(y, args)
            return r, r

        J, r = jax.jacfwd(residual, has_aux=True)(y)
    r = r.ravel()
    J = J.reshape(r.shape[0], y.shape[0])
    return r, J.T @ J, J.T @ r, 0.5 * jnp.sum(r * r), None


def damped_step(H, g, lam):
    """``d = -(H + lam diag(H))^-1 g`` by Cholesky of the unit-diagonal (Jacobi-scaled) matrix.

    Scaling keeps mixed units (radians beside millimetres) from wrecking the factorisation; a zero
    diagonal (a parameter nothing depends on) gets no step. Returns ``(d, predicted decrease)``.
    """
    diag = jnp.diagonal(H)
    big = jnp.maximum(jnp.max(diag), 1e-300)
    live = diag > 1e-14 * big
    s = jnp.where(live, jnp.sqrt(jnp.where(live, diag, 1.0)), 1.0)
    Hs = H / s[:, None] / s[None, :]
    Hs = jnp.where(live[:, None] & live[None, :], Hs, jnp.eye(H.shape[0], dtype=H.dtype))
    # A tiny ridge keeps the factorisation finite on (nearly) singular problems; rank is judged
    # on the information matrix afterwards, not here.
    Hs = Hs + (lam + 1e-12) * jnp.eye(H.shape[0], dtype=H.dtype)
    d = -la.cho_solve_looped(la.cholesky_looped(Hs), jnp.where(live, g / s, 0.0)) / s
    predicted = -(g @ d) - 0.5 * (d @ (H @ d))
    return d, predicted


class _State(eqx.Module):
    y_eval: Array  # the point evaluated next (trial point)
    r: Array  # residuals, normal equations and cost at the last accepted point
    H: Array
    g: Array
    cost: Array
    predicted: Array  # model decrease predicted for the step to y_eval
    lam: Array
    nu: Array
    terminate: Bool[Array, ""]
    num_steps: Int[Array, ""]
    num_accepted: Int[Array, ""]
    kept: Any  # normal_fn's fourth output at the last accepted point (None without one)


class NormalGaussNewton(optx.AbstractLeastSquaresSolver):
    """Gauss-Newton (``damping=False``) or Levenberg-Marquardt (``damping=True``, Nielsen's update
    of the damping ``lam`` with ``diag(J^T J)`` scaling) on the normal equations; ``y`` must be a
    flat vector (the driver passes the tangent increment of its unknowns).

    Attributes:
        rtol, atol: stop once the predicted decrease of the step taken is below
            ``rtol * cost + atol`` (cost ``= |r|^2 / 2``).
        damping: Levenberg-Marquardt when true.
        lam0: initial damping (relative to the unit-scaled diagonal) for Levenberg-Marquardt. Small:
            from the good starts calibration problems have, the first steps are Gauss-Newton's, and
            a damping left in the last steps would slow their final convergence (linearly, at rate
            ``lam``) to a point short of the optimum by more than round-off; a bad start raises it
            within a few rejected steps (Nielsen's update multiplies it by 2, 4, 8, ...).
        normal_fn: optional ``(y, args) -> (r, H, g)`` with ``r`` the flat residual of ``fn`` and
            ``H = J^T J``, ``g = J^T r`` its normal equations (closed form); ``None`` differentiates
            ``fn`` in forward mode. A fourth output, if any, is kept from the last accepted point
            in the final state (``state.kept``), beside its residual ``state.r``: the driver's
            covariance reads them instead of evaluating the normal equations once more.
        xscale: optional ``(p,)`` typical size of each unknown; a step below ``1e-12`` of it ends
            the iteration.
        kept_struct: the structure (``jax.ShapeDtypeStruct`` leaves) of ``normal_fn``'s fourth
            output where the caller knows it; ``None`` reads it off ``normal_fn`` (a trace of the
            normal equations for their shapes alone: the driver passes it).
    """

    rtol: float = 1e-12
    atol: float = 1e-30
    damping: bool = eqx.field(static=True, default=False)
    lam0: float = 1e-7
    norm: Callable = optx.max_norm
    normal_fn: Callable | None = None
    xscale: Array | None = None
    kept_struct: Any = eqx.field(static=True, default=None)

    def init(self, fn, y, args, options, f_struct, aux_struct, tags) -> _State:
        del fn, options, aux_struct, tags
        p = y.shape[0]
        kept = self.kept_struct
        if self.normal_fn is not None and kept is None:
            out = jax.eval_shape(self.normal_fn, y, args)
            kept = out[3] if len(out) > 3 else None
        kept = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), kept)
        m = int(np.prod(f_struct.shape))
        zero = jnp.zeros((), y.dtype)
        # The first step evaluates y0 and always accepts it (cost starts at inf).
        return _State(
            y_eval=y,
            r=jnp.zeros(m, y.dtype),
            H=jnp.zeros((p, p), y.dtype),
            g=jnp.zeros(p, y.dtype),
            cost=jnp.asarray(jnp.inf, y.dtype),
            predicted=jnp.asarray(jnp.inf, y.dtype),
            lam=jnp.asarray(self.lam0 if self.damping else 0.0, y.dtype) + zero,
            nu=jnp.asarray(2.0, y.dtype),
            terminate=jnp.array(False),
            num_steps=jnp.array(0),
            num_accepted=jnp.array(0),
            kept=kept,
        )

    def step(self, fn, y, args, options, state: _State, tags):
        del options, tags
        # One evaluation per step (one copy of the residual and its Jacobian in the program).
        r, H, g, cost, kept = _normal_equations(fn, self.normal_fn, state.y_eval, args)
        first = state.num_steps == 0
        small = state.predicted <= self.rtol * cost + self.atol
        actual = state.cost - cost
        # At the round-off floor (exact data) a step the model expected to gain almost nothing
        # fails to decrease the cost: the point held is as good as the arithmetic allows.
        stalled = (
            ~first & jnp.isfinite(cost) & (actual <= 0) & (state.predicted <= 1e-10 * state.cost)
        )
        if self.damping:
            rho = actual / jnp.maximum(state.predicted, 1e-300)
            accept = first | (jnp.isfinite(cost) & ((rho > 1e-4) | ((actual >= 0) & small)))
            # Nielsen's damping update (Madsen, Nielsen & Tingleff 2004, eq. 2.21).
            lam = jnp.where(
                first,
                state.lam,
                jnp.where(
                    accept,
                    state.lam * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3),
                    state.lam * state.nu,
                ),
            )
            nu = jnp.where(accept, 2.0, 2.0 * state.nu)
        else:
            accept = first | (jnp.isfinite(cost) & ~stalled)
            lam, nu = state.lam, state.nu
        pick = lambda new, old: jnp.where(accept, new, old)  # noqa: E731
        y_acc = pick(state.y_eval, y)
        r, H, g, cost = pick(r, state.r), pick(H, state.H), pick(g, state.g), pick(cost, state.cost)
        kept = jax.tree_util.tree_map(pick, kept, state.kept)
        d, predicted = damped_step(H, g, lam)
        # The next step is negligible against the unknowns' own size: converged (this is what ends
        # exact, noise-free fits, whose cost sits at round-off where relative decreases are noise).
        if self.xscale is not None:
            tiny_step = accept & (jnp.max(jnp.abs(d) / self.xscale) <= 1e-12)
        else:
            tiny_step = jnp.array(False)
        # Likewise when the model predicts the next step to gain nothing measurable: near a
        # solution Gauss-Newton's model is exact to second order, so the step is taken without the
        # evaluation that would only confirm it (one evaluation fewer per solve).
        # (Not while the damping is large: a heavily damped step is short because of the damping.)
        tiny_step = tiny_step | (
            accept & (lam <= 1e-3) & (predicted <= self.rtol * cost + self.atol)
        )
        # Stop after an accepted step whose predicted decrease was negligible (the point reached is
        # converged), when the data are fitted exactly, or when no decrease can be found any more.
        terminate = (
            (accept & ~first & small)
            | tiny_step
            | stalled
            | (cost <= self.atol)
            | ~jnp.isfinite(cost)
            | (lam > 1e16)
        )
        new_state = _State(
            y_eval=y_acc + d,
            r=r,
            H=H,
            g=g,
            cost=cost,
            predicted=predicted,
            lam=lam,
            nu=nu,
            terminate=terminate,
            num_steps=state.num_steps + 1,
            num_accepted=state.num_accepted + accept.astype(state.num_accepted.dtype),
            kept=kept,
        )
        # A negligible next step is still taken (no evaluation needed): the point returned is then
        # converged to round-off rather than short of it by that step.
        return jnp.where(tiny_step, y_acc + d, y_acc), new_state, None

    def terminate(self, fn, y, args, options, state: _State, tags):
        del fn, y, args, options, tags
        return state.terminate, optx.RESULTS.successful

    def postprocess(self, fn, y, aux, args, options, state: _State, tags, result):
        del fn, args, options, tags, result
        return y, aux, {"num_accepted": state.num_accepted}
