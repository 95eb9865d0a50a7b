"""The one-driver engine's figures, side by side in one run (issue: one optimistix solver).

Everything below runs through ``jaxcal.least_squares`` (optimistix, NormalGaussNewton); OpenCV is
the baseline, called once per problem in a Python loop on the same simulated problems (eye-in-hand,
20 stations, camera noise 0.1 deg / 0.5 mm, lengths in mm). Ratios are per problem against
``cv2.calibrateHandEye(PARK)`` / ``cv2.calibrateRobotWorldHandEye(SHAH)`` measured in this run.

- batched ``hand_eye(method="lm")`` with covariance (as called, and inside the user's ``jit``), and
  one call per problem;
- first call in a fresh process (``hand_eye``, ``solve_axbycz``), cold and with the persistent
  compilation cache warm; a second ``jaxcal calibrate hand-eye`` on the same files (wall time);
- 40 data sets of different sizes: total time (size buckets reuse compiled programs);
- ``robot_world_hand_eye(method="lm")`` batched, ``li`` against ``shah``;
- the implicit gradient against a forward solve.

Run: ``.venv/bin/python -m bench.bench_engine [--problems 1000]`` (about two minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import cv2
import jax
import jax.numpy as jnp
import numpy as np

import jaxcal as jc
from jaxcal import _compile
from jaxcal.lie import se3

SIGMA_ROT, SIGMA_T = np.radians(0.1), 0.5


def _timed(f, *a, repeat=1):
    t = time.perf_counter()
    for _ in range(repeat):
        out = jax.block_until_ready(f(*a))
    return (time.perf_counter() - t) / repeat, out


def _cv2_park(G, C):
    R, t = cv2.calibrateHandEye(
        list(G[:, :3, :3]),
        list(G[:, :3, 3:4]),
        list(C[:, :3, :3]),
        list(C[:, :3, 3:4]),
        method=cv2.CALIB_HAND_EYE_PARK,
    )
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, np.ravel(t)
    return X


def _fresh_process(code: str, cache_dir: str | None, *args: str) -> tuple[float, list[float]]:
    """Wall time of ``python -c code *args`` in a new process (the persistent cache off, or in a
    folder), and the numbers the code prints on its last line (its own timings)."""
    env = dict(os.environ)
    if cache_dir is None:
        env["JAXCAL_NO_CACHE"] = "1"
    else:
        env.pop("JAXCAL_NO_CACHE", None)
        env["XDG_CACHE_HOME"] = cache_dir
    t = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", code, *args], check=True, env=env, capture_output=True, text=True
    )
    wall = time.perf_counter() - t
    return wall, [float(v) for v in out.stdout.strip().splitlines()[-1].split()]


# A user's first call: data from a file (as a user has it), timed from inside the process: the
# import of jaxcal, then the first hand_eye call itself (validation, trace, compile, solve).
FIRST_HAND_EYE = """
import sys, time
t0 = time.perf_counter()
import jax, numpy as np, jaxcal as jc
t1 = time.perf_counter()
d = np.load(sys.argv[1])
t2 = time.perf_counter()
jax.block_until_ready(jc.hand_eye(d["G"], d["C"]).X)
print(t1 - t0, time.perf_counter() - t2)
"""
FIRST_AXBYCZ = """
import sys, time
import jax, numpy as np, jaxcal as jc
d = np.load(sys.argv[1])
t = time.perf_counter()
jax.block_until_ready(jc.solve_axbycz(d["A"], d["B"], d["C"]).X)
print(time.perf_counter() - t)
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", type=int, default=1000)
    ap.add_argument("--skip-processes", action="store_true", help="skip the fresh-process timings")
    args = ap.parse_args(argv)
    n = args.problems
    rows = []
    prob = jc.sim.hand_eye_problem(
        jax.random.PRNGKey(0),
        n_poses=20,
        rotation_noise=SIGMA_ROT,
        translation_noise=SIGMA_T,
        scale=1000.0,
        shape=(n,),
    )
    G, C = np.asarray(prob.T_base_gripper), np.asarray(prob.T_cam_target)
    k_cv = min(n, 300)
    t_park, X_cv = _timed(lambda: np.stack([_cv2_park(G[k], C[k]) for k in range(k_cv)]))
    park = t_park / k_cv
    err_cv = np.median(np.asarray(se3.distance(jnp.asarray(X_cv), prob.X[:k_cv])[1]))
    rows.append(("cv2 PARK, one call per problem", park, None, err_cv))

    # The batched call as a user makes it (validation in numpy, the batch split over the cores,
    # robust="auto"'s re-solve of the problems its screen flags), and inside the user's own jit
    # (inlined into their program: one thread of XLA's, no re-solve).
    eager = lambda G, C: jc.hand_eye(G, C, method="lm")  # noqa: E731
    user_jit = jax.jit(eager)
    for label, f in (
        ("hand_eye lm batched", eager),
        ("hand_eye lm batched in the user's jit", user_jit),
    ):
        t_compile, _ = _timed(f, G, C)
        t_batch, r = _timed(f, G, C, repeat=3)
        err = np.median(np.asarray(se3.distance(r.X, prob.X)[1]))
        ok = float(np.mean(np.asarray(r.ok)))
        rows.append(
            (f"{label} (+cov; first {t_compile:.1f} s; ok {ok:.3f})", t_batch / n, park, err)
        )

    k_call = min(n, 100)
    # Compile the single-problem programs first: the plain solve, and the robust re-solve that
    # robust="auto" runs for the ~1 % of clean problems whose screen flags a pose.
    [jc.hand_eye(G[k], C[k]).X for k in range(k_call)]
    t_call, _ = _timed(lambda: [jc.hand_eye(G[k], C[k]).X for k in range(k_call)])
    rows.append(("hand_eye lm, one call per problem", t_call / k_call, park, None))

    # 40 data sets of 10..49 poses: size buckets (masked padding) share compiled programs.
    sizes = np.arange(10, 50)
    big = jc.sim.hand_eye_problem(
        jax.random.PRNGKey(3),
        n_poses=int(sizes.max()),
        rotation_noise=SIGMA_ROT,
        translation_noise=SIGMA_T,
        scale=1000.0,
    )
    Gb, Cb = np.asarray(big.T_base_gripper), np.asarray(big.T_cam_target)
    t_sizes, _ = _timed(lambda: [jc.hand_eye(Gb[:s], Cb[:s]).X for s in sizes])
    rows.append(("40 data sets of 10..49 poses, total (s)", t_sizes, None, None))

    # Robot-world AX=YB.
    cells = jc.sim.robot_world_cell(jax.random.PRNGKey(4), 20, batch=(min(n, 200),))
    A_w, B_w = np.asarray(cells.T_base_gripper), np.asarray(cells.T_cam_world)
    k_s = A_w.shape[0]

    def cv_shah():
        for k in range(k_s):
            cv2.calibrateRobotWorldHandEye(
                list(B_w[k, :, :3, :3]),
                list(B_w[k, :, :3, 3:4]),
                list(np.linalg.inv(A_w[k])[:, :3, :3]),
                list(np.linalg.inv(A_w[k])[:, :3, 3:4]),
                method=cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
            )

    t_shah_cv, _ = _timed(cv_shah)
    shah_cv = t_shah_cv / k_s
    rows.append(("cv2 SHAH, one call per problem", shah_cv, None, None))
    for method in ("lm", "shah", "li"):
        f = jax.jit(lambda A, B, m=method: jc.robot_world_hand_eye(A, B, method=m))
        t_c, _ = _timed(f, A_w, B_w)
        t_b, rr = _timed(f, A_w, B_w, repeat=3)
        e = np.mean(np.asarray(se3.distance(rr.X, cells.X)[1]))
        rows.append((f"robot_world {method} batched (compile {t_c:.1f} s)", t_b / k_s, shah_cv, e))

    # Implicit gradient vs forward solve (one problem, compiled).
    G0, C0 = jnp.asarray(G[0]), jnp.asarray(C[0])
    fwd = jax.jit(lambda C: jc.hand_eye(G0, C).X[0, 3])
    grad = jax.jit(jax.grad(lambda C: jc.hand_eye(G0, C).X[0, 3]))
    fwd(C0), grad(C0)
    t_f, _ = _timed(fwd, C0, repeat=20)
    t_g, _ = _timed(grad, C0, repeat=20)
    rows.append((f"implicit gradient / forward solve = {t_g / t_f:.2f}x", t_g, None, None))

    print(
        f"one-driver engine ({jax.devices()[0].platform}, {os.cpu_count()} cpus), "
        f"{n} eye-in-hand problems x 20 stations, 0.1 deg / 0.5 mm, "
        f"{_compile.workers()} thread(s) for a batch"
    )
    print(f"{'what':62} {'ms/problem':>11} {'vs baseline':>12} {'median X mm':>12}")
    for name, t, base, e in rows:
        ratio = f"{base / t:11.1f}x" if base else f"{'':>12}"
        es = f"{e:12.4f}" if e is not None else f"{'':>12}"
        print(f"{name:62} {t * 1e3:11.4f} {ratio} {es}")

    if not args.skip_processes:
        with tempfile.TemporaryDirectory() as cache:
            data = os.path.join(cache, "data.npz")
            np.savez(data, G=G[1], C=C[1])
            cells3 = jc.sim.multi_robot_cell(jax.random.PRNGKey(1), 30)
            data3 = os.path.join(cache, "cell.npz")
            np.savez(data3, A=cells3.A, B=cells3.B, C=cells3.C)
            _, (imp, cold) = _fresh_process(FIRST_HAND_EYE, None, data)
            _fresh_process(FIRST_HAND_EYE, cache, data)
            _, (_, warm) = _fresh_process(FIRST_HAND_EYE, cache, data)
            _, (cold_c,) = _fresh_process(FIRST_AXBYCZ, None, data3)
            print(
                f"first hand_eye call in a fresh process (20 poses from a file): {cold:.1f} s cold,"
                f" {warm:.1f} s with the persistent cache (import jaxcal before it: {imp:.1f} s); "
                f"first solve_axbycz (30 stations): {cold_c:.1f} s cold"
            )
            with tempfile.TemporaryDirectory() as d:
                rp, cp = os.path.join(d, "robot.csv"), os.path.join(d, "cam.csv")
                for path, T in ((rp, G[0, :, :, :]), (cp, C[0])):
                    q, t = (np.asarray(a) for a in se3.to_qt(jnp.asarray(T)))
                    np.savetxt(
                        path,
                        np.concatenate([t, q], 1),
                        delimiter=",",
                        fmt="%.6f",
                        header="x,y,z,qw,qx,qy,qz",
                        comments="",
                    )
                cli = [
                    sys.executable,
                    "-m",
                    "jaxcal",
                    "calibrate",
                    "hand-eye",
                    "--robot",
                    rp,
                    "--sensor",
                    cp,
                ]
                env = dict(os.environ, XDG_CACHE_HOME=cache)
                env.pop("JAXCAL_NO_CACHE", None)
                subprocess.run(cli, check=True, env=env, capture_output=True)
                t = time.perf_counter()
                subprocess.run(cli, check=True, env=env, capture_output=True)
                print(
                    f"second `jaxcal calibrate hand-eye` on the same files: "
                    f"{time.perf_counter() - t:.1f} s wall"
                )
    return rows


if __name__ == "__main__":
    main()
