"""Maximum-likelihood hand-eye refinement in the absolute-pose form (DESIGN.md, measured notes).

Unknowns ``X`` and the fixed ``Y`` (``T_base_target`` eye-in-hand, ``T_gripper_target`` eye-to-hand)
with ``G_i X C_i = Y``; one 6-residual per pose compares the measured ``C_i = T_cam_target`` with
the predicted ``inv(X) inv(G_i) Y`` (:func:`_motions.pose_residuals`), whitened by the sensor noise
(given, or estimated from the residuals in two stages). ``X``'s covariance is the 6x6 marginal.

Two engines give the same optimum:

- ``"driver"``: the reference, ``jaxcal.least_squares`` (optimistix Gauss-Newton, implicit adjoint).
- ``"fast"``: the same Gauss-Newton with ``J^T J`` and ``J^T r`` in closed form per pose, a 12x12
  Cholesky solve and a fixed number of steps in one loop (under ``vmap`` nothing waits for the
  slowest problem), the noise re-estimated inside that loop and its last pass (no step) giving the
  information for the covariance; the implicit-function-theorem derivative is attached by a
  ``custom_jvp`` (full Hessian, as optimistix's ``ImplicitAdjoint``), so gradients agree with the
  driver's.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..lie import _se3 as se3
from ..lie import _so3 as so3
from ..solve import Pose, least_squares
from ..solve import _status
from . import _axxb_closed as cf
from .. import _linalg as la
from . import _axxb_stats as stats
from . import _motions as mo

NUM_PARAMS = 12
# Fast engine: Gauss-Newton steps from the start with the noise estimated there (stage 1), then
# after re-estimating it at the stage-1 point (stage 2). Three steps from a closed-form start reach
# the optimum to ~1e-11 (the tests check the driver's answer is matched); with known noise there is
# one stage.
STAGE_STEPS = (3, 2)
KNOWN_NOISE_STEPS = 4
_CONVERGED = 1e-9  # last step's Newton decrement (whitened cost units), relative to (1 + cost)


def _jl_inv_coefficient(theta_sq):
    """``d = (1 - (t/2) cot(t/2)) / t^2`` of ``Jl^-1 = I - [r]x/2 + d [r]x^2`` (series near 0)."""
    small = theta_sq < 1e-6
    t2 = jnp.where(small, 1.0, theta_sq)
    half = 0.5 * jnp.sqrt(t2)
    exact = (1.0 - half * jnp.cos(half) / jnp.sin(half)) / t2
    return jnp.where(small, 1.0 / 12.0 + theta_sq / 720.0 + theta_sq**2 / 30240.0, exact)


class Linearization(NamedTuple):
    """Per-pose residuals and the features whose weighted sums make ``J^T J`` and ``J^T r``."""

    rR: jax.Array  # (N, 3) rotation residuals Log(R_P^T R_C)
    rt: jax.Array  # (N, 3) translation residuals t_C - t_P
    rot: jax.Array  # (N, 44) features weighted by the squared rotation weight
    trans: jax.Array  # (N, 41) features weighted by the squared translation weight


def linearize(X, Y, Ginv, C) -> Linearization:
    """Residuals and normal-equation features at ``(X, Y)``.

    With ``P = inv(X) inv(G) Y`` the prediction and ``r = [r_R, r_t] = [Log(R_P^T R_C), t_C - t_P]``,
    the Jacobian for the right perturbations ``X Exp(dx)``, ``Y Exp(dy)`` is
    ``[[Jl^-1 R_P^T, 0, -Jl^-1, 0], [-[t_P]x, I, 0, -R_P]]``. Since ``Jl^-1(r)^T r = r`` and
    ``Jl^-T Jl^-1 = a I + c r r^T`` (``a = 1 - c |r|^2``, ``c = 2d - 1/4 - d^2 |r|^2`` with ``d`` the
    ``[r]x^2`` coefficient of ``Jl^-1``), every block of ``J^T J`` and ``J^T r`` is a weighted sum over
    the poses of a few outer products of ``u = R_P r_R``, ``r_R``, ``t_P`` and of ``R_P``: ``J`` is
    never formed, and one reduction per weight gives all blocks (:func:`assemble`).
    """
    RX, tX = X[:3, :3], X[:3, 3]
    RY, tY = Y[:3, :3], Y[:3, 3]
    RGi, tGi = Ginv[:, :3, :3], Ginv[:, :3, 3]
    RXt = RX.T
    RP = mo.mm(RXt[None], mo.mm(RGi, RY[None]))
    tP = mo.mv(RXt[None], mo.mv(RGi, tY[None]) + tGi - tX)
    rR = so3.log_matrix(mo.mm(jnp.swapaxes(RP, -1, -2), C[:, :3, :3]))
    rt = C[:, :3, 3] - tP
    th2 = jnp.sum(rR * rR, -1)
    d = _jl_inv_coefficient(th2)
    c = 2.0 * d - 0.25 - d * d * th2
    a = 1.0 - c * th2
    u = mo.mv(RP, rR)
    n = RP.shape[0]
    outer = lambda x, y: (x[:, :, None] * y[:, None, :]).reshape(n, 9)  # noqa: E731
    RP9 = RP.reshape(n, 9)
    rot = jnp.concatenate([
        a[:, None], c[:, None] * outer(u, u), c[:, None] * outer(u, rR), c[:, None] * outer(rR, rR),
        a[:, None] * RP9, u, rR, th2[:, None],
    ], -1)
    txRP = jnp.cross(tP[:, :, None], RP, axis=1)  # [t_P]x R_P, column by column
    trans = jnp.concatenate([
        jnp.sum(tP * tP, -1)[:, None], outer(tP, tP), tP, txRP.reshape(n, 9), RP9,
        jnp.cross(tP, rt), rt, mo.mv(jnp.swapaxes(RP, -1, -2), rt), jnp.sum(rt * rt, -1)[:, None],
    ], -1)
    return Linearization(rR, rt, rot, trans)


def assemble(lin: Linearization, wr2, wt2):
    """``(H, g, cost)``: ``J^T J`` (12x12), ``J^T r`` and ``|r|^2 / 2`` of the residuals weighted by
    ``sqrt(wr2)`` (rotation) and ``sqrt(wt2)`` (translation) per pose."""
    fr = jnp.einsum("n,nf->f", wr2, lin.rot)
    ft = jnp.einsum("n,nf->f", wt2, lin.trans)
    m3 = lambda v: v.reshape(3, 3)  # noqa: E731
    sa, Cuu, Cur, Crr, aRP = fr[0], m3(fr[1:10]), m3(fr[10:19]), m3(fr[19:28]), m3(fr[28:37])
    su, sr, sth2 = fr[37:40], fr[40:43], fr[43]
    stt, Ttt, st, TxR, sRP = ft[0], m3(ft[1:10]), ft[10:13], m3(ft[13:22]), m3(ft[22:31])
    stxr, srt, sRr, srt2 = ft[31:34], ft[34:37], ft[37:40], ft[40]
    eye = jnp.eye(3, dtype=fr.dtype)
    swt = jnp.sum(wt2)
    Z = jnp.zeros((3, 3), fr.dtype)
    H_fxfx = sa * eye + Cuu + stt * eye - Ttt
    H_fxrx = so3.hat(st)
    H_fxfy = -(aRP + Cur)
    H_fxry = -TxR
    H_rxry = -sRP
    H_fyfy = sa * eye + Crr
    H = jnp.block([
        [H_fxfx, H_fxrx, H_fxfy, H_fxry],
        [H_fxrx.T, swt * eye, Z, H_rxry],
        [H_fxfy.T, Z, H_fyfy, Z],
        [H_fxry.T, H_rxry.T, Z, swt * eye],
    ])
    g = jnp.concatenate([su + stxr, srt, -sr, -sRr])
    return H, g, 0.5 * (sth2 + srt2)


def normal_equations(X, Y, Ginv, C, wr2, wt2):
    """``(H, g, cost)`` at ``(X, Y)`` (see :func:`linearize`)."""
    return assemble(linearize(X, Y, Ginv, C), wr2, wt2)


def noise_weights(noise, mask):
    """Squared weights ``(wr2, wt2)`` per pose from the sensor noise ``(sigma_rot, sigma_trans)``."""
    m = mask.astype(noise.dtype)
    return m / noise[0] ** 2, m / noise[1] ** 2


def residual_weights(rR, rt, mask, robust: bool, length_scale):
    """Squared weights from the residuals' noise scale (:func:`_motions.noise_scale`)."""
    s_r, s_t = mo.noise_scale(jnp.concatenate([rR, rt], -1), mask, robust, NUM_PARAMS, length_scale)
    m = mask.astype(rR.dtype)
    return jax.lax.stop_gradient(m / s_r**2), jax.lax.stop_gradient(m / s_t**2)


def block_weights(wr2, wt2):
    """``(N, 6)`` residual multipliers from the squared weights."""
    return jnp.concatenate([jnp.broadcast_to(jnp.sqrt(wr2)[:, None], (wr2.shape[0], 3)),
                            jnp.broadcast_to(jnp.sqrt(wt2)[:, None], (wt2.shape[0], 3))], -1)


def linear_start(G, C, mask):
    """``(X0, Y0)`` by linear algebra alone, in O(N): Andreff's rotation (ALGORITHMS.md 1.4) over all
    pairs ``i < j`` of the poses in ``mask``, then both translations by the linear least squares of
    ``R_Gi t_X - t_Y = -R_Gi R_X t_Ci - t_Gi`` and ``R_Y`` the projection of ``sum R_Gi R_X R_Ci``.

    The all-pairs Kronecker sum factorises: with ``A_ij = inv(G_i) G_j``, ``B_ij = C_i inv(C_j)``,
    ``R_A (x) R_B = K_i K_j^T`` with ``K_i = R_Gi^T (x) R_Ci``; the pairs ``j < i`` contribute the
    transpose and ``i = j`` the identity, so ``S + S^T = K K^T - sum(m^2) I`` with ``K = sum m_i K_i``
    and Andreff's null vector (the top eigenvector of ``S + S^T``) is the top eigenvector of
    ``K K^T`` (by repeated squaring): no per-pair work at all. Sign-free (no quaternion or logarithm branch), exact without
    noise.
    """
    m = mask.astype(G.dtype)
    RG, tG = G[:, :3, :3], G[:, :3, 3]
    RC, tC = C[:, :3, :3], C[:, :3, 3]
    # kron(R_G^T, R_C)[(a, b), (c, d)] = R_G[c, a] R_C[b, d], summed over the poses.
    K = jnp.einsum("n,nca,nbd->abcd", m, RG, RC).reshape(9, 9)
    RX = cf.andreff_rotation_from_vector(la.top_eigenvector(K @ K.T))
    # Translations: rows [R_Gi, -I] [t_X; t_Y] = e_i; normal equations
    # [[s I, -Rs^T], [-Rs, s I]] [t_X; t_Y] = [b1; b2], eliminate t_Y = (b2 + Rs t_X) / s.
    e = -mo.mv(RG, mo.mv(RX[None], tC)) - tG
    sm = jnp.maximum(jnp.sum(m), 1.0)
    eye = jnp.eye(3, dtype=G.dtype)
    Rs = jnp.sum(m[:, None, None] * RG, 0)
    b1 = jnp.sum(m[:, None] * mo.mv(jnp.swapaxes(RG, -1, -2), e), 0)
    b2 = -jnp.sum(m[:, None] * e, 0)
    tX = la.pinv_solve(sm * eye - Rs.T @ Rs / sm, b1 + Rs.T @ b2 / sm)
    tY = (b2 + Rs @ tX) / sm
    RY = la.nearest_rotation(jnp.sum(m[:, None, None] * mo.mm(RG, mo.mm(RX[None], RC)), 0))
    return cf._pose(RX, tX), cf._pose(RY, tY)


def residual_fn(x, args):
    """Residual function of the driver: ``x = {"X": Pose, "Y": Pose}``, ``args = (G, C)``."""
    G, C = args
    return mo.pose_residuals(x["X"].T, x["Y"].T, G, C)


# --------------------------------------------------------------------------------------------
# Implicit gradient of the fast engine
# --------------------------------------------------------------------------------------------


def _loss(delta, X, Y, G, C, wts):
    r = mo.pose_residuals(X @ se3.exp(delta[:6]), Y @ se3.exp(delta[6:]), G, C) * wts
    return 0.5 * jnp.sum(r * r)


@jax.custom_jvp
def implicit_correction(X, Y, G, C, wts):
    """Zero in value; its derivative is the implicit-function-theorem sensitivity of the optimum
    ``(X, Y)`` (right tangents) to the data ``G, C``: ``-H^-1 d(grad)/d(data)`` with ``H`` the full
    Hessian of the weighted cost. ``X``, ``Y``, ``wts`` are treated as constants."""
    return jnp.zeros(NUM_PARAMS, X.dtype)


@implicit_correction.defjvp
def _implicit_correction_jvp(primals, tangents):
    X, Y, G, C, wts = primals
    dG, dC = tangents[2], tangents[3]
    z = jnp.zeros(NUM_PARAMS, X.dtype)
    H = jax.hessian(_loss)(z, X, Y, G, C, wts)
    grad_at = lambda G, C: jax.grad(_loss)(z, X, Y, G, C, wts)  # noqa: E731
    _, dg = jax.jvp(grad_at, (G, C), (dG, dC))
    return z, -la.sym_solve(H, dg)


def _attach_gradient(X, Y, G, C, wts):
    delta = implicit_correction(X, Y, G, C, wts)
    return X @ se3.exp(delta[:6]), Y @ se3.exp(delta[6:])


# --------------------------------------------------------------------------------------------
# Both engines
# --------------------------------------------------------------------------------------------


class Refined(NamedTuple):
    X: jax.Array
    Y: jax.Array
    wr2: jax.Array  # final squared weights per pose (robust weights included)
    wt2: jax.Array
    num_steps: jax.Array
    converged: jax.Array
    robust_weights: jax.Array
    stats: tuple  # (cov, std, rank, condition, s2, rms_rot, rms_trans), see statistics()


def refine(G, C, X0, Y0, mask, noise, *, noise_known: bool, robust=None, robust_threshold=None,
           robust_scale: bool = False, engine: str = "fast") -> Refined:
    """Refine ``(X0, Y0)`` on the poses in ``mask``.

    Args:
        noise: ``(sigma_rot, sigma_trans)`` of the sensor when ``noise_known``; else ignored and the
            weights come from the residuals: at the start, then again at the stage-1 optimum.
        robust, robust_threshold: robust loss (IRLS in the driver; forces the driver engine).
        robust_scale: estimate the noise scale by medians (outliers present).
        engine: ``"fast"`` or ``"driver"``.
    """
    if robust is not None:
        engine = "driver"
    if engine == "fast":
        return _refine_fast(G, C, X0, Y0, mask, noise, noise_known, robust_scale)
    if engine == "driver":
        return _refine_driver(G, C, X0, Y0, mask, noise, noise_known, robust, robust_threshold, robust_scale)
    raise ValueError(f"solver must be 'fast' or 'driver', got {engine!r}")


def _refine_fast(G, C, X0, Y0, mask, noise, noise_known, robust_scale) -> Refined:
    G_c, C_c = jax.lax.stop_gradient(G), jax.lax.stop_gradient(C)
    Ginv = se3.inverse(G_c)
    scale = mo.length_scale(C_c[:, :3, 3])
    n = G.shape[0]
    total = KNOWN_NOISE_STEPS if noise_known else sum(STAGE_STEPS)
    ones = jnp.ones(n, G.dtype)
    wr2, wt2 = noise_weights(noise, mask) if noise_known else (ones, ones)

    def body(k, carry):
        X, Y, wr2, wt2, dec, _, _, _ = carry
        lin = linearize(X, Y, Ginv, C_c)
        if not noise_known:
            new_r, new_t = residual_weights(lin.rR, lin.rt, mask, robust_scale, scale)
            redo = (k == 0) | (k == STAGE_STEPS[0])
            wr2, wt2 = jnp.where(redo, new_r, wr2), jnp.where(redo, new_t, wt2)
        H, g, cost = assemble(lin, wr2, wt2)
        step = k < total  # the last pass only evaluates the solution
        delta = -la.spd_solve(H + jnp.diag(1e-12 * jnp.diagonal(H) + 1e-300), g)
        delta = jnp.where(step, delta, 0.0)
        dec = jnp.where(step, -(g @ delta), dec)
        return X @ se3.exp(delta[:6]), Y @ se3.exp(delta[6:]), wr2, wt2, dec, H, cost, lin

    X, Y = jax.lax.stop_gradient(X0), jax.lax.stop_gradient(Y0)
    lin0 = jax.eval_shape(linearize, X, Y, Ginv, C_c)
    zeros = lambda s: jnp.zeros(s.shape, s.dtype)  # noqa: E731
    init = (X, Y, wr2, wt2, jnp.array(jnp.inf, X.dtype), jnp.zeros((12, 12), X.dtype),
            jnp.array(0.0, X.dtype), jax.tree_util.tree_map(zeros, lin0))
    X, Y, wr2, wt2, dec, H, cost, lin = jax.lax.fori_loop(0, total + 1, body, init)
    X, Y = _attach_gradient(X, Y, G, C, block_weights(wr2, wt2))
    converged = dec <= _CONVERGED * (1.0 + cost)
    return Refined(X, Y, wr2, wt2, jnp.array(total, jnp.int32), converged, jnp.ones(n, G.dtype),
                   statistics_from(H, cost, lin.rR, lin.rt, mask, noise_known))


def _refine_driver(G, C, X0, Y0, mask, noise, noise_known, robust, robust_threshold, robust_scale) -> Refined:
    G_c, C_c = jax.lax.stop_gradient(G), jax.lax.stop_gradient(C)
    scale = mo.length_scale(C_c[:, :3, 3])
    X, Y = jax.lax.stop_gradient(X0), jax.lax.stop_gradient(Y0)
    n_stages = 1 if noise_known else 2
    steps = jnp.array(0, jnp.int32)
    for k in range(n_stages):
        if noise_known:
            wr2, wt2 = noise_weights(noise, mask)
        else:
            res = mo.pose_residuals(X, Y, G_c, C_c)
            wr2, wt2 = residual_weights(res[:, :3], res[:, 3:], mask, robust_scale or robust is not None, scale)
        last = k == n_stages - 1
        sol = least_squares(
            residual_fn, {"X": Pose(X), "Y": Pose(Y)}, (G, C) if last else (G_c, C_c), method="gn",
            weights=block_weights(wr2, wt2), robust=robust, robust_threshold=robust_threshold,
        )
        X, Y = sol.x["X"], sol.x["Y"]
        steps = steps + sol.num_steps.astype(jnp.int32)
    rw = jax.lax.stop_gradient(sol.robust_weights)
    wr2, wt2 = wr2 * rw, wt2 * rw
    return Refined(X, Y, wr2, wt2, steps, sol.status_code != _status.MAX_STEPS, rw,
                   statistics(X, Y, G, C, wr2, wt2, mask, noise_known))


def statistics_from(H, cost, rR, rt, mask, noise_known: bool):
    """``(cov, std, rank, condition, s2, rms_rot, rms_trans)`` from the information ``H`` and cost at
    the solution: the 6x6 marginal of ``s^2 H^-1`` for ``X``, with ``s^2 = 1`` (known noise) or
    ``|r_w|^2 / (6 n - 12)``, and the residual RMS over the poses in ``mask``."""
    dof = jnp.maximum(6.0 * jnp.sum(mask) - NUM_PARAMS, 1.0)
    s2 = jnp.array(1.0, H.dtype) if noise_known else 2.0 * cost / dof
    cov, std, rank, cond = stats.covariance(stats.marginal_information(H, 6), s2)
    rms_r, rms_t = stats.rms_rotation_translation(jnp.concatenate([rR, rt], -1), mask)
    return cov, std, rank, cond, s2, rms_r, rms_t


def statistics(X, Y, G, C, wr2, wt2, mask, noise_known: bool):
    """:func:`statistics_from` at ``(X, Y)`` with the squared weights ``wr2``, ``wt2``."""
    lin = linearize(X, Y, se3.inverse(G), C)
    H, _, cost = assemble(lin, wr2, wt2)
    return statistics_from(H, cost, lin.rR, lin.rt, mask, noise_known)
