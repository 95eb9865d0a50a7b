"""Absolute accuracy before and after kinematic calibration, on simulated robots.

Each robot (UR5e, Puma 560; millimetres) gets random errors of 1 mm / 0.1 deg on every DH parameter.
A 6-D tracker (0.02 mm / 0.002 deg) or a laser tracker's reflector (0.02 mm, positions only)
measures the tool at 50 random joint configurations; jaxcal identifies the base and tool frames and
every DH error the data determine (the report says which it fixes and why). Accuracy is the position
error at 50 other configurations, against fresh measurements there; the noise floor is what the true
robot scores against the same measurements.

    python examples/kinematics_accuracy.py [--configs 50] [--seed 0]
"""

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import jaxcal as jc
from jaxcal.lie import se3

DEG = np.pi / 180
TRACKER = (0.002 * DEG, 0.02)


def run(name, kind, n, key):
    m = jc.kinematics.robot(name, unit="mm")
    kq, kh, ke, kn, kn2 = jax.random.split(key, 5)
    true, _ = jc.sim.robot_with_errors(ke, m, 1.0, 0.1 * DEG)
    B = se3.exp(jnp.array([0.1, -0.2, 2.3, 1500.0, -200.0, 300.0]))  # T_tracker_base
    X = se3.exp(jnp.array([0.05, 0.1, -0.1, 10.0, 20.0, 100.0]))  # T_flange_tool
    q, q2 = jc.sim.joint_configurations(kq, m, n), jc.sim.joint_configurations(kh, m, 50)
    if kind == "pose":
        meas = jc.sim.tracker_poses(kn, true, q, B, X, *TRACKER)
        test = np.asarray(jc.sim.tracker_poses(kn2, true, q2, B, X, *TRACKER))[:, :3, 3]
        r = jc.calibrate_kinematics(m, q, meas, sigma=TRACKER)
        nominal = jc.calibrate_kinematics(m, q, meas, fixed=m.parameter_names, sigma=TRACKER)
        pos = lambda res: np.asarray(res.predict(q2))[:, :3, 3]  # noqa: E731
        truth = np.asarray(B @ true.forward(q2) @ X)[:, :3, 3]
    else:
        t = X[:3, 3]
        meas = jc.sim.tracker_points(kn, true, q, B, t, TRACKER[1])
        test = np.asarray(jc.sim.tracker_points(kn2, true, q2, B, t, TRACKER[1]))
        r = jc.calibrate_kinematics(m, q, meas, kind="point", sigma=TRACKER[1])
        nominal = jc.calibrate_kinematics(
            m, q, meas, kind="point", fixed=m.parameter_names, sigma=TRACKER[1]
        )
        pos = lambda res: np.asarray(res.predict(q2))  # noqa: E731
        truth = np.asarray(se3.apply(B @ true.forward(q2), t))

    def rms(P):
        return float(np.sqrt(np.mean(np.sum((P - test) ** 2, -1))))

    return r, rms(pos(nominal)), rms(pos(r)), rms(truth)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--configs", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    key = jax.random.PRNGKey(args.seed)
    rows = []
    for i, (name, kind) in enumerate([("ur5e", "pose"), ("puma560", "pose"), ("ur5e", "point")]):
        r, nom, cal, floor = run(name, kind, args.configs, jax.random.fold_in(key, i))
        rows.append((name, kind, len(r.names), len(r.fixed), nom, cal, floor, r.status))
        if i == 0:
            print(r.summary(), "\n")
    print(
        f"held-out position error (rms over 50 configurations, mm), {args.configs} "
        f"calibration configurations"
    )
    print(
        f"{'robot':<9}{'data':<7}{'unknowns':>9}{'fixed':>7}{'nominal':>10}{'calibrated':>12}"
        f"{'noise floor':>13}{'ratio':>7}  status"
    )
    for name, kind, nu, nf, nom, cal, floor, status in rows:
        print(
            f"{name:<9}{kind:<7}{nu:>9}{nf:>7}{nom:>10.4f}{cal:>12.4f}{floor:>13.4f}"
            f"{cal / floor:>7.2f}  {status}"
        )


if __name__ == "__main__":
    main()
