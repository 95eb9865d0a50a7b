"""Maximum-likelihood hand-eye refinement in the absolute-pose form (DESIGN.md, measured notes).

Unknowns ``X`` and the fixed ``Y`` (``T_base_target`` eye-in-hand, ``T_gripper_target`` eye-to-hand)
with ``G_i X C_i = Y``; one 6-residual per pose compares the measured ``C_i = T_cam_target`` with
the predicted ``inv(X) inv(G_i) Y`` (:func:`_motions.pose_residuals`), whitened by the sensor noise
(given, or estimated from the residuals in two stages). ``X``'s covariance is the 6x6 marginal.

Two engines give the same optimum:

- ``"driver"``: the reference, ``jaxcal.least_squares`` (optimistix Gauss-Newton, implicit adjoint).
- ``"fast"``: the same Gauss-Newton with the per-pose 6x12 Jacobian in closed form, 12x12 normal
  equations and Cholesky, a fixed number of steps (no while loop: under ``vmap`` nothing waits for
  the slowest problem), and the implicit-function-theorem derivative attached by a ``custom_jvp``
  (full Hessian, as optimistix's ``ImplicitAdjoint``), so gradients agree with the driver's.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..lie import _se3 as se3
from ..lie import _so3 as so3
from ..solve import Pose, least_squares
from ..solve import _status
from . import _axxb_closed as cf
from . import _axxb_stats as stats
from . import _motions as mo

NUM_PARAMS = 12
# Fast engine: Gauss-Newton steps from the closed-form start (stage 1), and after re-estimating the
# noise scale (stage 2). Four steps reach the optimum to ~1e-11 (DESIGN.md); the test checks the
# driver's answer is matched.
STAGE_STEPS = (4, 2)
KNOWN_NOISE_STEPS = 5
_CONVERGED = 1e-12  # last step's Newton decrement, relative to (1 + cost)


def _jl_inv_coefficient(theta_sq):
    """``d = (1 - (t/2) cot(t/2)) / t^2`` of ``Jl^-1 = I - [r]x/2 + d [r]x^2`` (series near 0)."""
    small = theta_sq < 1e-6
    t2 = jnp.where(small, 1.0, theta_sq)
    half = 0.5 * jnp.sqrt(t2)
    exact = (1.0 - half * jnp.cos(half) / jnp.sin(half)) / t2
    return jnp.where(small, 1.0 / 12.0 + theta_sq / 720.0 + theta_sq**2 / 30240.0, exact)


def normal_equations(X, Y, Ginv, C, wr2, wt2):
    """``(H, g, cost)`` of the weighted pose residuals: ``H = J^T J`` (12x12), ``g = J^T r``, in closed
    form per pose, never forming ``J``.

    With ``P = inv(X) inv(G) Y`` the prediction and ``r = [r_R, r_t] = [Log(R_P^T R_C), t_C - t_P]``,
    the Jacobian for the right perturbations ``X Exp(dx)``, ``Y Exp(dy)`` is
    ``[[Jl^-1 R_P^T, 0, -Jl^-1, 0], [-[t_P]x, I, 0, -R_P]]``. Since ``Jl^-1(r)^T r = r`` and
    ``K = Jl^-T Jl^-1 = I + (2d - 1/4 - d^2 |r|^2) [r]x^2``, every block of ``J^T J`` and ``J^T r`` is a
    short product of ``R_P``, ``t_P``, ``r`` and ``K``. ``wr2``, ``wt2``: squared rotation and
    translation weights per pose ``(N,)``.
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
    eye = jnp.eye(3, dtype=X.dtype)
    K = eye + c[:, None, None] * (rR[:, :, None] * rR[:, None, :] - th2[:, None, None] * eye)
    RPK = mo.mm(RP, K)
    RKR = mo.mm(RPK, jnp.swapaxes(RP, -1, -2))
    tx = so3.hat(tP)
    txtx = jnp.sum(tP * tP, -1)[:, None, None] * eye - tP[:, :, None] * tP[:, None, :]
    txRP = mo.mm(tx, RP)

    def wsum(w, a):
        return jnp.sum(w.reshape(w.shape + (1,) * (a.ndim - 1)) * a, 0)

    st = jnp.sum(wt2)
    Z = jnp.zeros((3, 3), X.dtype)
    H_fxfx = wsum(wr2, RKR) + wsum(wt2, txtx)
    H_fxrx = wsum(wt2, tx)
    H_fxfy = -wsum(wr2, RPK)
    H_fxry = -wsum(wt2, txRP)
    H_rxry = -wsum(wt2, RP)
    H_fyfy = wsum(wr2, K)
    H = jnp.block([
        [H_fxfx, H_fxrx, H_fxfy, H_fxry],
        [H_fxrx.T, st * eye, Z, H_rxry],
        [H_fxfy.T, Z, H_fyfy, Z],
        [H_fxry.T, H_rxry.T, Z, st * eye],
    ])
    g = jnp.concatenate([
        wsum(wr2, mo.mv(RP, rR)) + wsum(wt2, jnp.cross(tP, rt)),
        wsum(wt2, rt),
        -wsum(wr2, rR),
        -wsum(wt2, mo.mv(jnp.swapaxes(RP, -1, -2), rt)),
    ])
    cost = 0.5 * (jnp.sum(wr2 * th2) + jnp.sum(wt2 * jnp.sum(rt * rt, -1)))
    return H, g, cost


def _squared_weights(wts):
    return wts[:, 0] ** 2, wts[:, 3] ** 2


def linear_start(G, C, mask):
    """``(X0, Y0)`` by linear algebra alone, in O(N): Andreff's rotation (ALGORITHMS.md 1.4) over all
    pairs ``i < j`` of the poses in ``mask``, then both translations by the linear least squares of
    ``R_Gi t_X - t_Y = -R_Gi R_X t_Ci - t_Gi`` and ``R_Y`` the projection of ``sum R_Gi R_X R_Ci``.

    The all-pairs Kronecker sum factorises: with ``A_ij = inv(G_i) G_j``, ``B_ij = C_i inv(C_j)``,
    ``R_A (x) R_B = (R_Gi^T (x) R_Ci)(R_Gj (x) R_Cj^T)``, so ``sum_{i<j} = sum_j P_j (R_Gj (x) R_Cj^T)``
    with ``P_j`` the running sum of the first factors: no per-pair work. Sign-free (no quaternion
    or logarithm branch), exact without noise.
    """
    m = mask.astype(G.dtype)
    RG, tG = G[:, :3, :3], G[:, :3, 3]
    RC, tC = C[:, :3, :3], C[:, :3, 3]
    n = G.shape[0]
    # kron(R_G^T, R_C)[(a, b), (c, d)] = R_G[c, a] R_C[b, d]; kron(R_G, R_C^T)[(a, b), (c, d)] = R_G[a, c] R_C[d, b].
    K1 = (jnp.swapaxes(RG, -1, -2)[:, :, None, :, None] * RC[:, None, :, None, :]).reshape(n, 9, 9)
    K2 = (RG[:, :, None, :, None] * jnp.swapaxes(RC, -1, -2)[:, None, :, None, :]).reshape(n, 9, 9)
    mK1 = m[:, None, None] * K1
    P = jnp.cumsum(mK1, 0) - mK1  # sum over i < j
    S = jnp.einsum("nij,njk->ik", m[:, None, None] * P, K2)
    RX = cf.andreff_rotation_from_sum(S)
    # Translations: rows [R_Gi, -I] [t_X; t_Y] = e_i.
    e = -mo.mv(RG, mo.mv(RX[None], tC)) - tG
    sm = jnp.sum(m)
    eye = jnp.eye(3, dtype=G.dtype)
    Rs = jnp.sum(m[:, None, None] * RG, 0)
    N = jnp.block([[sm * eye, -Rs.T], [-Rs, sm * eye]])
    b = jnp.concatenate([jnp.sum(m[:, None] * mo.mv(jnp.swapaxes(RG, -1, -2), e), 0), -jnp.sum(m[:, None] * e, 0)])
    t = cf._sym_solve(N, b)
    RY = so3.project(jnp.sum(m[:, None, None] * mo.mm(RG, mo.mm(RX[None], RC)), 0))
    return cf._pose(RX, t[:3]), cf._pose(RY, t[3:])


def residual_fn(x, args):
    """Residual function of the driver: ``x = {"X": Pose, "Y": Pose}``, ``args = (G, C)``."""
    G, C = args
    return mo.pose_residuals(x["X"].T, x["Y"].T, G, C)


# --------------------------------------------------------------------------------------------
# Fast engine
# --------------------------------------------------------------------------------------------


def gauss_newton(X, Y, Ginv, C, wts, steps: int):
    """``steps`` Gauss-Newton updates (a tiny relative damping keeps Cholesky defined when the data
    leave a direction undetermined; it does not move the optimum). Returns ``(X, Y, converged)``
    with ``converged`` judged by the last step's Newton decrement."""
    wr2, wt2 = _squared_weights(wts)
    dec = jnp.array(jnp.inf, X.dtype)
    cost = jnp.array(0.0, X.dtype)
    for _ in range(steps):
        H, g, cost = normal_equations(X, Y, Ginv, C, wr2, wt2)
        L = jnp.linalg.cholesky(H + jnp.diag(1e-12 * jnp.diagonal(H) + 1e-300))
        delta = -jax.scipy.linalg.cho_solve((L, True), g)
        dec = -(g @ delta)
        X = X @ se3.exp(delta[:6])
        Y = Y @ se3.exp(delta[6:])
    return X, Y, dec <= _CONVERGED * (1.0 + cost)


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
    return z, -jnp.linalg.solve(H, dg)


def _attach_gradient(X, Y, G, C, wts):
    delta = implicit_correction(X, Y, G, C, wts)
    return X @ se3.exp(delta[:6]), Y @ se3.exp(delta[6:])


# --------------------------------------------------------------------------------------------
# Both engines: staged solve with noise estimation
# --------------------------------------------------------------------------------------------


def refine(G, C, X0, Y0, mask, noise, *, noise_known: bool, robust=None, robust_threshold=None,
           robust_scale: bool = False, engine: str = "fast"):
    """Refine ``(X0, Y0)`` on the poses in ``mask``.

    Args:
        noise: ``(sigma_rot, sigma_trans)`` of the sensor when ``noise_known``; else ignored and the
            weights come from the residuals: at the start, then again at the stage-1 optimum.
        robust, robust_threshold: robust loss (IRLS in the driver; forces the driver engine).
        robust_scale: estimate the noise scale by medians (outliers present).
        engine: ``"fast"`` or ``"driver"``.

    Returns:
        ``(X, Y, wts, num_steps, converged, robust_weights)`` with ``wts`` the final ``(N, 6)``
        residual weights (robust weights not included).
    """
    if robust is not None:
        engine = "driver"
    n = G.shape[0]
    G_c, C_c = jax.lax.stop_gradient(G), jax.lax.stop_gradient(C)
    Ginv = se3.inverse(G_c)
    X, Y = jax.lax.stop_gradient(X0), jax.lax.stop_gradient(Y0)
    scale = mo.length_scale(C_c[:, :3, 3])

    def weights_at(X, Y):
        if noise_known:
            return mo.block_weights(noise[0], noise[1], n, mask)
        res = mo.pose_residuals(X, Y, G_c, C_c)
        s_r, s_t = mo.noise_scale(res, mask, robust_scale or robust is not None, NUM_PARAMS, scale)
        return jax.lax.stop_gradient(mo.block_weights(s_r, s_t, n, mask))

    stages = (KNOWN_NOISE_STEPS,) if noise_known else STAGE_STEPS
    steps = jnp.array(0, jnp.int32)
    converged = jnp.array(True)
    block_w = jnp.ones(n, X.dtype)
    for k, n_steps in enumerate(stages):
        wts = weights_at(X, Y)
        last = k == len(stages) - 1
        if engine == "fast":
            X, Y, conv = gauss_newton(X, Y, Ginv, C_c, wts, n_steps)
            steps = steps + n_steps
            if last:
                X, Y = _attach_gradient(X, Y, G, C, wts)
        elif engine == "driver":
            data = (G, C) if last else (G_c, C_c)
            sol = least_squares(
                residual_fn, {"X": Pose(X), "Y": Pose(Y)}, data, method="gn", weights=wts,
                robust=robust, robust_threshold=robust_threshold,
            )
            X, Y = sol.x["X"], sol.x["Y"]
            steps = steps + sol.num_steps.astype(jnp.int32)
            conv = sol.status_code != _status.MAX_STEPS
            block_w = sol.robust_weights
        else:
            raise ValueError(f"solver must be 'fast' or 'driver', got {engine!r}")
        converged = converged & conv if last else converged
    return X, Y, wts, steps, converged, jax.lax.stop_gradient(block_w)


def statistics(X, Y, G, C, wts, mask, noise_known: bool):
    """Covariance of ``X`` (6x6 marginal of the 12x12 ``s^2 (J^T J)^-1``), its rank and condition,
    the noise variance ``s^2`` (1 for known noise, else ``|r_w|^2 / (6 n - 12)``) and residual RMS."""
    wr2, wt2 = _squared_weights(wts)
    info, _, cost = normal_equations(X, Y, se3.inverse(G), C, wr2, wt2)
    dof = jnp.maximum(6.0 * jnp.sum(mask) - NUM_PARAMS, 1.0)
    s2 = jnp.array(1.0, X.dtype) if noise_known else 2.0 * cost / dof
    cov, std, rank, cond = stats.covariance(stats.marginal_information(info, 6), s2)
    rms_r, rms_t = stats.rms_rotation_translation(mo.pose_residuals(X, Y, G, C), mask)
    return cov, std, rank, cond, s2, rms_r, rms_t
