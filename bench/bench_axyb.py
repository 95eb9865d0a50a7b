"""Robot-world / hand-eye AX=YB: jaxcal (batched and per call) against OpenCV SHAH and LI.

The same simulated cells for every method (20 views each, camera noise 0.1 deg / 0.5 mm). OpenCV is
called once per problem in a Python loop; jaxcal solves the whole batch in one compiled call
(compile time reported apart) and, per call, one problem at a time through the same compiled code.
Accuracy is the mean error of ``X = T_gripper_cam`` and ``Y = T_base_world``.

Run: ``.venv/bin/python -m bench.bench_axyb [--problems 200] [--poses 20]``
"""

from __future__ import annotations

import argparse
import time

import cv2
import jax
import numpy as np

import jaxcal as jc
from jaxcal.lie import se3

CV = {"cv2 SHAH": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, "cv2 LI": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}


def _cv2_solve(A, B, method):
    """OpenCV's A X = Z B with A = T_cam_world, B = T_gripper_base: returns (T_world_base,
    T_cam_gripper)."""
    R_bw, t_bw, R_gc, t_gc = cv2.calibrateRobotWorldHandEye(
        list(A[:, :3, :3]),
        list(A[:, :3, 3:4]),
        list(B[:, :3, :3]),
        list(B[:, :3, 3:4]),
        method=method,
    )
    X, Z = np.eye(4), np.eye(4)
    X[:3, :3], X[:3, 3] = R_bw, t_bw.ravel()
    Z[:3, :3], Z[:3, 3] = R_gc, t_gc.ravel()
    return X, Z


def _errors(X, Y, cells):
    ax, dx = se3.distance(X, cells.X)
    ay, dy = se3.distance(Y, cells.Y)
    return [np.degrees(np.mean(ax)), np.mean(dx), np.degrees(np.mean(ay)), np.mean(dy)]


def _timed(fn, *args):
    t = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--problems", type=int, default=200)
    p.add_argument("--poses", type=int, default=20)
    p.add_argument("--per-call", type=int, default=20, help="problems timed one call at a time")
    args = p.parse_args(argv)
    n = args.problems
    cells = jc.sim.robot_world_cell(jax.random.PRNGKey(0), args.poses, batch=(n,))
    G, C = cells.T_base_gripper, cells.T_cam_world
    Gi = se3.inverse(G)
    A_np, B_np = np.asarray(C), np.asarray(Gi)
    rows = []

    for name, method in CV.items():
        t = time.perf_counter()
        sols = [_cv2_solve(A_np[k], B_np[k], method) for k in range(n)]
        dt = time.perf_counter() - t
        X = np.linalg.inv(np.stack([s[1] for s in sols]))
        Y = np.linalg.inv(np.stack([s[0] for s in sols]))
        rows.append((name, dt / n, None, None, _errors(X, Y, cells)))

    # jaxcal: the closed forms in OpenCV's arrangement (same numbers), the joint LM on the cell.
    runs = {
        "jaxcal shah": lambda g, c: jc.solve_axyb(c, se3.inverse(g), method="shah"),
        "jaxcal li": lambda g, c: jc.solve_axyb(c, se3.inverse(g), method="li"),
        "jaxcal lm": lambda g, c: jc.robot_world_hand_eye(g, c),
    }
    for name, fn in runs.items():
        _, compile_s = _timed(fn, G, C)  # first call compiles the batched solver
        r, batch_s = _timed(fn, G, C)
        fn(G[0], C[0])  # compile the single-problem solver
        k = min(args.per_call, n)
        t = time.perf_counter()
        for i in range(k):
            jax.block_until_ready(fn(G[i], C[i]).X)
        per_call = (time.perf_counter() - t) / k
        if name == "jaxcal lm":
            X, Y = r.X, r.Y
        else:  # OpenCV's arrangement: X = T_world_base, Y = T_cam_gripper
            X, Y = se3.inverse(r.Y), se3.inverse(r.X)
        assert np.all(r.ok), name
        rows.append((name, batch_s / n, per_call, compile_s, _errors(X, Y, cells)))

    cv_best = min(row[1] for row in rows if row[0].startswith("cv2"))
    print(
        f"AX=YB robot-world/hand-eye: {n} problems x {args.poses} poses, noise 0.1 deg / 0.5 mm "
        f"({jax.devices()[0].platform}, {jax.device_count()} device)"
    )
    print(
        f"{'method':14} {'batched ms/prob':>15} {'per call ms':>12} {'compile s':>10} "
        f"{'vs best cv2':>11} "
        f"{'X deg':>8} {'X mm':>7} {'Y deg':>8} {'Y mm':>7}"
    )
    for name, per_prob, per_call, comp, e in rows:
        pc = f"{per_call * 1e3:12.3f}" if per_call is not None else f"{'-':>12}"
        cs = f"{comp:10.1f}" if comp is not None else f"{'-':>10}"
        print(
            f"{name:14} {per_prob * 1e3:15.3f} {pc} {cs} {cv_best / per_prob:10.1f}x "
            f"{e[0]:8.4f} {e[1]:7.3f} {e[2]:8.4f} {e[3]:7.3f}"
        )
    return rows


if __name__ == "__main__":
    main()
