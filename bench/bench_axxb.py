"""Hand-eye AX=XB: jaxcal (one vmapped call, and per call) against cv2.calibrateHandEye's five
methods.

The same simulated eye-in-hand problems for every method (20 stations each, camera noise 0.1 deg /
0.5 mm per axis, lengths in mm). OpenCV is called once per problem in a Python loop; jaxcal solves
the whole batch in one compiled call (LM + 6x6 covariance; compile time reported apart) and, per
call, one problem at a time through the single-problem compiled code. Errors are medians over the
problems of the rotation angle (deg) and translation distance (mm) of ``X = T_gripper_cam``.

Run: ``.venv/bin/python -m bench.bench_axxb [--problems 1000] [--poses 20] [--per-call 50]``
"""

from __future__ import annotations

import argparse
import time

import cv2
import jax
import numpy as np

import jaxcal as jc
from jaxcal.lie import se3

SIGMA_ROT, SIGMA_T = np.radians(0.1), 0.5
CV = {
    "cv2 TSAI": cv2.CALIB_HAND_EYE_TSAI,
    "cv2 PARK": cv2.CALIB_HAND_EYE_PARK,
    "cv2 HORAUD": cv2.CALIB_HAND_EYE_HORAUD,
    "cv2 ANDREFF": cv2.CALIB_HAND_EYE_ANDREFF,
    "cv2 DANIILIDIS": cv2.CALIB_HAND_EYE_DANIILIDIS,
}


def _cv2_solve(G, C, method):
    """OpenCV's gripper2base = T_base_gripper, target2cam = T_cam_target; returns cam2gripper =
    X."""
    R, t = cv2.calibrateHandEye(
        list(G[:, :3, :3]),
        list(G[:, :3, 3:4]),
        list(C[:, :3, :3]),
        list(C[:, :3, 3:4]),
        method=method,
    )
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, np.ravel(t)
    return X


def _median_errors(X, X_true):
    angle, dist = se3.distance(jax.numpy.asarray(X), X_true)
    return float(np.degrees(np.median(np.asarray(angle)))), float(np.median(np.asarray(dist)))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--problems", type=int, default=1000)
    p.add_argument("--poses", type=int, default=20)
    p.add_argument("--per-call", type=int, default=50, help="problems timed one call at a time")
    args = p.parse_args(argv)
    n = args.problems
    prob = jc.sim.hand_eye_problem(
        jax.random.PRNGKey(0),
        n_poses=args.poses,
        rotation_noise=SIGMA_ROT,
        translation_noise=SIGMA_T,
        scale=1000.0,
        shape=(n,),
    )
    G, C = prob.T_base_gripper, prob.T_cam_target
    G_np, C_np = np.asarray(G), np.asarray(C)
    rows = []
    for name, method in CV.items():
        t = time.perf_counter()
        X = np.stack([_cv2_solve(G_np[k], C_np[k], method) for k in range(n)])
        rows.append((name, (time.perf_counter() - t) / n, None, None, _median_errors(X, prob.X)))

    @jax.jit
    def batched(G, C):
        return jc.hand_eye(G, C, method="lm")

    t = time.perf_counter()
    jax.block_until_ready(batched(G, C))
    compile_batched = time.perf_counter() - t
    t = time.perf_counter()
    r = jax.block_until_ready(batched(G, C))
    batch_s = time.perf_counter() - t
    assert r.covariance.shape == (n, 6, 6)
    ok = float(np.mean(np.asarray(r.ok)))

    t = time.perf_counter()
    jax.block_until_ready(
        jc.hand_eye(G[0], C[0], method="lm").X
    )  # compiles the single-problem code
    compile_single = time.perf_counter() - t
    k = min(args.per_call, n)
    t = time.perf_counter()
    for i in range(k):
        jax.block_until_ready(jc.hand_eye(G[i], C[i], method="lm").X)
    per_call = (time.perf_counter() - t) / k
    err = _median_errors(r.X, prob.X)
    rows.append(("jaxcal lm (vmap)", batch_s / n, None, compile_batched, err))
    rows.append(("jaxcal lm (call)", per_call, None, compile_single, err))

    park = dict((row[0], row[1]) for row in rows)["cv2 PARK"]
    print(
        f"AX=XB eye-in-hand: {n} problems x {args.poses} stations, camera noise 0.1 deg / 0.5 mm "
        f"({jax.devices()[0].platform}, {jax.device_count()} device); jaxcal status ok: {ok:.3f}"
    )
    print(
        f"{'method':18} {'ms/problem':>11} {'compile s':>10} {'speed vs cv2 PARK':>18} "
        f"{'median X deg':>13} {'median X mm':>12}"
    )
    for name, per_prob, _, comp, (e_deg, e_mm) in rows:
        cs = f"{comp:10.1f}" if comp is not None else f"{'-':>10}"
        print(
            f"{name:18} {per_prob * 1e3:11.4f} {cs} {park / per_prob:17.1f}x "
            f"{e_deg:13.5f} {e_mm:12.4f}"
        )
    return rows


if __name__ == "__main__":
    main()
