"""Kinematic identification of many simulated robots: one vmapped jaxcal call against
``scipy.optimize.least_squares`` in a Python loop, on the same data.

Each robot is a UR5e (mm) with random errors of 1 mm / 0.1 deg on every DH parameter, measured by a
6-D tracker (0.02 mm / 0.002 deg) at the same 50 joint configurations. Unknowns: base and tool
frames and the 16 identifiable DH errors (jaxcal's identifiability report on the configurations).
scipy minimises the same residual (``log(T_meas^-1 T_pred)``, weighted by the tracker noise) from
the same start with its LM and finite-difference Jacobian. Accuracy: held-out position error against
fresh tracker measurements at 50 other configurations (the noise floor is the true robot's).

Run: ``.venv/bin/python -m bench.bench_kinematics [--robots 1000] [--scipy 100]`` (scipy is timed
per robot on the first ``--scipy`` robots: 1000 of them take minutes).
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import least_squares as scipy_lsq
from scipy.spatial.transform import Rotation

import jaxcal as jc
from jaxcal.kinematics._calibrate import _initial_frames
from jaxcal.lie import se3

DEG = np.pi / 180
TRACKER = (0.002 * DEG, 0.02)


def _np_exp(xi):
    """SE(3) exp for the [rotation, translation] tangent (numpy, for the scipy side)."""
    phi, rho = xi[:3], xi[3:]
    th = np.linalg.norm(phi)
    R = Rotation.from_rotvec(phi).as_matrix()
    K = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]])
    if th < 1e-8:
        J = np.eye(3) + 0.5 * K
    else:
        J = np.eye(3) + (1 - np.cos(th)) / th**2 * K + (th - np.sin(th)) / th**3 * K @ K
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, J @ rho
    return T


def _np_log(T):
    """SE(3) log, batched over the leading axis (numpy, vectorised)."""
    phi = Rotation.from_matrix(T[:, :3, :3]).as_rotvec()
    t = np.linalg.norm(phi, axis=1)
    K = np.zeros((len(T), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -phi[:, 2], phi[:, 1], -phi[:, 0]
    K = K - np.swapaxes(K, 1, 2)
    small = t < 1e-6
    ts = np.where(small, 1.0, t)
    c = np.where(small, 1 / 12, 1 / ts**2 - (1 + np.cos(ts)) / (2 * ts * np.sin(ts)))
    Jinv = np.eye(3) - 0.5 * K + c[:, None, None] * K @ K
    return np.concatenate([phi, np.einsum("nij,nj->ni", Jinv, T[:, :3, 3])], 1)


def _np_dh(links, q):
    """Standard DH forward kinematics (numpy), batched over configurations."""
    T = np.broadcast_to(np.eye(4), (len(q), 4, 4)).copy()
    for i in range(links.shape[0]):
        th, d, a, al = links[i, 0] + q[:, i], links[i, 1], links[i, 2], links[i, 3]
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        A = np.zeros((len(q), 4, 4))
        A[:, 0] = np.stack([ct, -st * ca, st * sa, a * ct], -1)
        A[:, 1] = np.stack([st, ct * ca, -ct * sa, a * st], -1)
        A[:, 2, 1], A[:, 2, 2], A[:, 2, 3], A[:, 3, 3] = sa, ca, d, 1.0
        T = T @ A
    return T


def _scipy_fit(nominal_links, free, q, T, B0, X0):
    w = np.array([1 / TRACKER[0]] * 3 + [1 / TRACKER[1]] * 3)
    Tinv = np.linalg.inv(T)

    def resid(x):
        B, X = B0 @ _np_exp(x[:6]), X0 @ _np_exp(x[6:12])
        e = np.zeros(nominal_links.size)
        e[free] = x[12:]
        pred = B @ _np_dh(nominal_links + e.reshape(nominal_links.shape), q) @ X
        return (_np_log(Tinv @ pred) * w).ravel()

    out = scipy_lsq(resid, np.zeros(12 + len(free)), method="lm", xtol=1e-12, ftol=1e-12)
    x = out.x
    e = np.zeros(nominal_links.size)
    e[free] = x[12:]
    return (
        B0 @ _np_exp(x[:6]),
        X0 @ _np_exp(x[6:12]),
        nominal_links + e.reshape(nominal_links.shape),
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=1000)
    p.add_argument(
        "--scipy", type=int, default=100, help="robots solved by scipy (timed per robot)"
    )
    p.add_argument("--configs", type=int, default=50)
    args = p.parse_args(argv)
    n, n_sp = args.robots, args.robots if args.scipy is None else min(args.scipy, args.robots)
    m = jc.kinematics.robot("ur5e", unit="mm")
    key = jax.random.PRNGKey(0)
    kq, kh, ke, kn, kh2 = jax.random.split(key, 5)
    q = jc.sim.joint_configurations(kq, m, args.configs)
    q2 = jc.sim.joint_configurations(kh, m, 50)
    B = se3.exp(jnp.array([0.1, -0.2, 2.3, 1500.0, -200.0, 300.0]))
    X = se3.exp(jnp.array([0.05, 0.1, -0.1, 10.0, 20.0, 100.0]))
    robots = jax.vmap(lambda k: jc.sim.robot_with_errors(k, m, 1.0, 0.1 * DEG)[0])(
        jax.random.split(ke, n)
    )
    T = jax.vmap(lambda r, k: jc.sim.tracker_poses(k, r, q, B, X, *TRACKER))(
        robots, jax.random.split(kn, n)
    )
    T2 = jax.vmap(lambda r, k: jc.sim.tracker_poses(k, r, q2, B, X, *TRACKER))(
        robots, jax.random.split(kh2, n)
    )
    T_true2 = jax.vmap(lambda r: B @ r.forward(q2) @ X)(robots)

    first = jc.calibrate_kinematics(
        m, q, T[0], sigma=TRACKER
    )  # identifiability on these configurations
    fixed = first.fixed
    solve = jax.jit(
        jax.vmap(lambda Ti: jc.calibrate_kinematics(m, q, Ti, fixed=fixed, sigma=TRACKER))
    )
    t0 = time.perf_counter()
    r = jax.block_until_ready(solve(T))
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    r = jax.block_until_ready(solve(T))
    t_jax = time.perf_counter() - t0

    def held_out(P):
        return np.sqrt(
            np.mean(
                np.sum((np.asarray(P)[..., :3, 3] - np.asarray(T2)[: len(P), :, :3, 3]) ** 2, -1),
                -1,
            )
        )

    pred = jax.vmap(lambda res: res.predict(q2))(r)
    err_jax = held_out(pred)
    floor = held_out(T_true2)
    nominal = held_out(jnp.broadcast_to(B @ m.forward(q2) @ X, T2.shape))

    names = m.parameter_names
    free = np.array(
        [names.index(nm) for nm in names if nm not in fixed and not nm.startswith("beta")]
    )
    links0 = np.asarray(m.links)[:, :4]
    free4 = np.array([(i // 5) * 4 + (i % 5) for i in free])
    qn, Tn = np.asarray(q), np.asarray(T)
    t0 = time.perf_counter()
    sp_pred = []
    for k in range(n_sp):
        B0, X0 = (np.asarray(v) for v in _initial_frames("pose", m.forward(q), T[k], jnp.eye(4)))
        Bk, Xk, Lk = _scipy_fit(links0, free4, qn, Tn[k], B0, X0)
        sp_pred.append(Bk @ _np_dh(Lk, np.asarray(q2)) @ Xk)
    t_sp = time.perf_counter() - t0
    err_sp = held_out(np.stack(sp_pred))
    diff = np.max(np.abs(np.stack(sp_pred)[..., :3, 3] - np.asarray(pred)[:n_sp, :, :3, 3]))

    ok = np.mean(np.asarray(r.status_code) == 0)
    print(
        f"{n} UR5e robots x {args.configs} configurations, tracker {TRACKER[1]} mm / 0.002 deg, "
        f"{len(free)} DH errors + base + tool identified"
    )
    print(f"{'method':<28}{'per robot':>14}{'held-out rms (median)':>24}")
    print(f"{'nominal model':<28}{'':>14}{np.median(nominal):>21.4f} mm")
    print(
        f"{'jaxcal vmapped (1 call)':<28}{t_jax / n * 1e3:>11.2f} ms{np.median(err_jax):>21.4f} mm"
        f"   (compile + first call {t_first:.1f} s, {ok:.1%} ok)"
    )
    print(
        f"{'scipy least_squares loop':<28}{t_sp / n_sp * 1e3:>11.2f} "
        f"ms{np.median(err_sp):>21.4f} mm"
        f"   ({n_sp} robots)"
    )
    print(f"{'  jaxcal on those robots':<28}{'':>14}{np.median(err_jax[:n_sp]):>21.4f} mm")
    steps = np.asarray(r.solution.num_steps)
    print(f"{'  jaxcal LM steps':<28}{'':>14}   median {np.median(steps):.0f}, max {steps.max()}")
    print(f"{'noise floor (true robot)':<28}{'':>14}{np.median(floor):>21.4f} mm")
    print(
        f"speed-up jaxcal / scipy: {t_sp / n_sp / (t_jax / n):.1f}x;  max |prediction difference| "
        f"{diff:.2e} mm"
    )


if __name__ == "__main__":
    main()
