"""``jaxcal sweep``: Monte-Carlo noise sweep of hand-eye methods on simulated eye-in-hand cells."""

from __future__ import annotations

import functools

import numpy as np


def _problem(key, level, n_poses, max_rot, max_trans):
    import jaxcal as jc

    # level in [0, 1] scales both noise components together (mm units).
    p = jc.sim.hand_eye_problem(
        key,
        n_poses=n_poses,
        rotation_noise=level * max_rot,
        translation_noise=level * max_trans,
        scale=1000.0,
    )
    return (p.T_base_gripper, p.T_cam_target), p.X


def _solver(data, method):
    import jaxcal as jc

    return jc.hand_eye(*data, method=method)


def run_sweep(args) -> int:
    import jax

    import jaxcal as jc

    for name, value in (("--levels", args.levels), ("--trials", args.trials)):
        if value < 1:
            raise ValueError(f"{name} must be at least 1, got {value}")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    levels = np.linspace(1.0 / args.levels, 1.0, args.levels)
    problem = functools.partial(
        _problem,
        n_poses=args.poses,
        max_rot=np.radians(args.max_rotation_noise_deg),
        max_trans=args.max_translation_noise,
    )
    solvers = {m: functools.partial(_solver, method=m) for m in methods}
    sweeps = jc.study.monte_carlo(
        problem, levels, args.trials, jax.random.PRNGKey(args.seed), solvers, progress=True
    )
    print(
        f"noise level 1.0 = {args.max_rotation_noise_deg} deg and "
        f"{args.max_translation_noise} mm (1-sigma per axis)"
    )
    for s in sweeps.values():
        print(s.table(unit="mm"))
    jc.study.plot_sweep(
        sweeps, args.plot, unit="mm", title=f"hand-eye, {args.poses} stations, {args.trials} trials"
    )
    print(f"plot: {args.plot}")
    return 0
