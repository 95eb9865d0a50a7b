"""Problems per second of a Monte-Carlo sweep: jaxcal (one vmapped, compiled call per chunk) vs a
Python loop of cv2.calibrateHandEye (PARK) and of scipy.optimize.least_squares on the same
maximum-likelihood residual. All baselines run in this process on the same problems. The first
sweep's wall time, compile included, is the quick tier's (``study.monte_carlo(optimize=None)`` at
this size); the throughput is the optimised tier's."""

from __future__ import annotations

import time

import cv2
import jax
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

import jaxcal as jc
from jaxcal import _compile

N_PROBLEMS = 10_000
N_POSES = 20
SIGMA_ROT, SIGMA_T = np.radians(0.1), 0.5  # deg -> rad, mm


def problem(key, level):
    p = jc.sim.hand_eye_problem(
        key,
        n_poses=N_POSES,
        rotation_noise=level * SIGMA_ROT,
        translation_noise=level * SIGMA_T,
        scale=1000.0,
    )
    return (p.T_base_gripper, p.T_cam_target), p.X


def solve_lm(data):
    return jc.hand_eye(*data, method="lm")


def _scipy_residual(params, G, C):
    # Same model as hand_eye's ML form: X = T_gripper_cam, Y = T_base_target, C_pred = X^-1 G^-1 Y.
    RX, tX = Rotation.from_rotvec(params[:3]).as_matrix(), params[3:6]
    RY, tY = Rotation.from_rotvec(params[6:9]).as_matrix(), params[9:12]
    RG, tG = G[:, :3, :3], G[:, :3, 3]
    R_pred = np.einsum("ji,nkj,kl->nil", RX, RG, RY)  # RX^T RG^T RY
    t_pred = np.einsum("ji,nkj,nk->ni", RX, RG, tY[None] - tG) - RX.T @ tX
    rot = Rotation.from_matrix(np.einsum("nji,njk->nik", R_pred, C[:, :3, :3])).as_rotvec()
    return np.concatenate([rot / SIGMA_ROT, (C[:, :3, 3] - t_pred) / SIGMA_T], 1).ravel()


def _cv2_park(G, C):
    R, t = cv2.calibrateHandEye(
        list(G[:, :3, :3]),
        list(G[:, :3, 3]),
        list(C[:, :3, :3]),
        list(C[:, :3, 3]),
        method=cv2.CALIB_HAND_EYE_PARK,
    )
    return R, t


def main(n_problems: int = N_PROBLEMS, n_loop: int = 300) -> None:
    key = jax.random.PRNGKey(0)

    def sweep_s(key, **kw):
        t0 = time.perf_counter()
        out = jc.study.monte_carlo(problem, [1.0], n_problems, key, solve_lm, chunk_size=1024, **kw)
        return time.perf_counter() - t0, out

    # The whole sweep cold (compile included, as a user's first sweep: the quick tier at this
    # size), then again warm; then the optimised tier (its own trace and compile),
    # and warm: the throughput.
    cold_s, _ = sweep_s(key)
    quick_s, _ = sweep_s(jax.random.PRNGKey(1))
    upgrade_s, _ = sweep_s(jax.random.PRNGKey(1), optimize=True)
    jax_s, sweep = sweep_s(jax.random.PRNGKey(1), optimize=True)
    jax_rate = n_problems / jax_s

    keys = jax.random.split(jax.random.PRNGKey(1), n_loop)
    data = [jax.device_get(problem(k, 1.0)) for k in keys]
    t0 = time.perf_counter()
    cv_err = []
    for (G, C), X in data:
        R, t = _cv2_park(np.asarray(G), np.asarray(C))
        cv_err.append(np.linalg.norm(t.ravel() - np.asarray(X)[:3, 3]))
    cv_rate = n_loop / (time.perf_counter() - t0)

    n_scipy = max(20, n_loop // 5)
    t0 = time.perf_counter()
    sp_err = []
    for (G, C), X in data[:n_scipy]:
        G, C, X = np.asarray(G), np.asarray(C), np.asarray(X)
        R, t = _cv2_park(G, C)  # same start as jaxcal's default init
        Y0 = np.mean(
            G @ np.block([[R, t.reshape(3, 1)], [np.zeros((1, 3)), np.ones((1, 1))]]) @ C, axis=0
        )
        U, _, Vt = np.linalg.svd(Y0[:3, :3])
        x0 = np.concatenate(
            [
                Rotation.from_matrix(R).as_rotvec(),
                t.ravel(),
                Rotation.from_matrix(U @ Vt).as_rotvec(),
                Y0[:3, 3],
            ]
        )
        sol = least_squares(_scipy_residual, x0, args=(G, C), method="lm")
        sp_err.append(np.linalg.norm(sol.x[3:6] - X[:3, 3]))
    sp_rate = n_scipy / (time.perf_counter() - t0)

    jax_err = np.median(np.asarray(sweep.translation_error))
    # The loops' medians are over their own (smaller) samples: jaxcal on the same problems too.
    Gs = np.stack([np.asarray(d[0][0]) for d in data[:n_scipy]])
    Cs = np.stack([np.asarray(d[0][1]) for d in data[:n_scipy]])
    Xs = np.stack([np.asarray(d[1]) for d in data[:n_scipy]])
    same = np.linalg.norm(np.asarray(solve_lm((Gs, Cs)).X)[:, :3, 3] - Xs[:, :3, 3], axis=-1)
    cv_same = np.median(cv_err[:n_scipy])
    print(
        f"{n_problems} eye-in-hand problems x {N_POSES} poses, noise 0.1 deg / 0.5 mm, "
        f"{jax.local_device_count()} device(s)"
    )
    print(f"{'solver':<34} {'problems/s':>12} {'ratio vs cv2':>13} {'median trans err (mm)':>22}")
    print(
        f"{'jaxcal hand_eye lm (vmapped)':<34} {jax_rate:12.1f} "
        f"{jax_rate / cv_rate:13.1f} {jax_err:22.4f}"
    )
    quick_rate = n_problems / quick_s
    print(
        f"{'  (its quick tier, LLVM level 0)':<34} {quick_rate:12.1f} {quick_rate / cv_rate:13.1f}"
    )
    print(f"{'cv2 PARK, Python loop':<34} {cv_rate:12.1f} {1.0:13.1f} {np.median(cv_err):22.4f}")
    print(
        f"{'scipy least_squares lm, loop':<34} {sp_rate:12.1f} {sp_rate / cv_rate:13.2f} "
        f"{np.median(sp_err):22.4f}"
    )
    print(
        f"(median error on scipy's {n_scipy} problems: jaxcal {np.median(same):.4f}, cv2 PARK "
        f"{cv_same:.4f}, scipy {np.median(sp_err):.4f} mm)"
    )
    print(
        f"(the first {n_problems}-problem sweep, compile included: {cold_s:.1f} s (quick tier); "
        f"the optimised tier's first sweep, its compile included: {upgrade_s:.1f} s; "
        f"{_compile.workers()} thread(s); loops timed on {n_loop} and {n_scipy} problems)"
    )


if __name__ == "__main__":
    main()
