"""Monte-Carlo noise sweep for eye-in-hand AX=XB: jaxcal's maximum-likelihood LM vs Tsai vs Park.

6 noise levels x 1000 trials, every trial a new random cell (20 stations, mm units); all trials of a
level solve in one vectorised, compiled call. Prints median errors and 1-sigma coverage per level
and writes noise_sweep.png (error vs noise with the predicted 1-sigma band).

    python examples/noise_sweep.py [--trials 1000] [--plot noise_sweep.png]
"""

import argparse
import functools
import time

import jax
import numpy as np

import jaxcal as jc

MAX_ROT = np.radians(0.3)  # level 1.0: 0.3 deg per axis on the camera pose
MAX_TRANS = 1.5  # and 1.5 mm


def problem(key, level, n_poses=20):
    p = jc.sim.hand_eye_problem(
        key,
        n_poses=n_poses,
        rotation_noise=level * MAX_ROT,
        translation_noise=level * MAX_TRANS,
        scale=1000.0,
    )
    return (p.T_base_gripper, p.T_cam_target), p.X


def solver(data, method):
    return jc.hand_eye(*data, method=method)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--plot", default="noise_sweep.png")
    args = ap.parse_args()
    levels = np.linspace(1 / 6, 1.0, 6)
    solvers = {m: functools.partial(solver, method=m) for m in ("lm", "tsai", "park")}
    t0 = time.perf_counter()
    sweeps = jc.study.monte_carlo(
        problem, levels, args.trials, jax.random.PRNGKey(0), solvers, progress=True
    )
    print(
        f"{len(levels)} levels x {args.trials} trials x {len(solvers)} methods in "
        f"{time.perf_counter() - t0:.1f} s"
    )
    print(f"level 1.0 = {np.degrees(MAX_ROT):.2f} deg / {MAX_TRANS} mm per axis")
    for s in sweeps.values():
        print(s.table(unit="mm"))
    lm = sweeps["lm"]
    print(
        "lm 1-sigma coverage per dof (rx ry rz tx ty tz), all levels pooled:",
        np.round(lm.coverage().mean(0), 3),
    )
    for name in ("tsai", "park"):
        ratio = np.median(np.asarray(sweeps[name].translation_error), 1) / np.median(
            np.asarray(lm.translation_error), 1
        )
        print(f"median translation error {name} / lm per level: {np.round(ratio, 3)}")
    jc.study.plot_sweep(sweeps, args.plot, unit="mm", title="eye-in-hand AX=XB, 20 stations")
    print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
