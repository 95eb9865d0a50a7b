"""PECNN vs hand-eye calibration on a simulated 6-DOF parallel platform (cf. Zhou et al., Table
VIII).

    .venv/bin/python examples/pecnn_table.py [--quick] [--png pecnn_table.png] [--seed 0]

Data (jc.sim.parallel_robot_dataset): 25 LHS positions x 40 LHS attitudes = 1000 poses in a 50x30x30
mm box and 10/4/3 deg; split 9:1; each split's poses paired with a shuffled copy: 900 training and
100 test pairs ``(B, A)``: ``B`` the measured camera motion, ``A`` the robot motion as the
controller reports it (nominal kinematics). The platform has joint and leg errors, the camera a
pose-dependent bias, so ``A`` is not exactly ``X B X^-1`` for any rigid ``X``.

Each method predicts ``A`` from ``B`` on the 100 test pairs; errors are the Euclidean distance of
the predicted translation (mm) and the rotation angle (deg), mean +- sd over the test pairs:
- Tsai, LM: ``X`` from ``jc.solve_axxb`` on the training pairs, prediction ``X B X^-1``;
- direct: ``X`` measured by an ideal external tracker with its own noise (no calibration fit);
- simulator X: the exact ``X`` of the simulation (with non-rigid errors a fitted X can do better: it
  absorbs the pose-independent part of the kinematic errors);
- PECNN: ``jc.learn.fit_pecnn`` (100 epochs, Adam 1e-3, ensemble of 5 initialisations trained under
  vmap; the row is the ensemble mean; "members" gives the members' mean error +- sd across members);
- PECNN+skip: the same with an affine skip path (our addition, not the paper's).
Then PECNN with 100/300/900 training pairs, and everything again with the non-rigid errors set to
zero.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxcal as jc
from jaxcal.lie import se3


def errors(pred, truth):
    ang, dist = se3.distance(pred, truth)
    return np.asarray(dist), np.rad2deg(np.asarray(ang))


def rigid_prediction(X, B):
    return X @ B @ se3.inverse(X)


def axxb_rows(d):
    rows = []
    for method in ("tsai", "lm"):
        try:
            X = jc.solve_axxb(d.A_train, d.B_train, method=method).X
        except (AttributeError, ImportError, NotImplementedError) as exc:
            print(
                f"note: jc.solve_axxb(method={method!r}) unavailable ({exc}); row skipped",
                file=sys.stderr,
            )
            continue
        rows.append(
            (
                method.upper() if method == "lm" else "Tsai",
                errors(rigid_prediction(X, d.B_test), d.A_test),
            )
        )
    return rows


def direct_row(d, key, tracker_noise=(np.deg2rad(0.005), 0.02)):
    # An ideal laser tracker measures the platform and camera frames once, each with noise (rad, mm)
    # per axis; X follows directly, with no fit.
    k1, k2 = jax.random.split(key)

    def meas(k, T):
        s = jnp.concatenate(
            [
                tracker_noise[0] * jax.random.normal(k, (3,)),
                tracker_noise[1] * jax.random.normal(jax.random.fold_in(k, 1), (3,)),
            ]
        )
        return se3.retract(T, s)

    T_tr_platform = se3.identity()
    X_direct = se3.inverse(meas(k1, T_tr_platform)) @ meas(k2, T_tr_platform @ d.X)
    return ("direct (tracker)", errors(rigid_prediction(X_direct, d.B_test), d.A_test))


def pecnn_rows(d, key, n_pairs, epochs, n_models, label=""):
    rows, times = [], []
    # A random subset: the pairs are ordered by pose index, i.e. by LHS position.
    sub = np.sort(
        np.asarray(jax.random.permutation(jax.random.fold_in(key, n_pairs), d.A_train.shape[0]))[
            :n_pairs
        ]
    )
    for skip in (False, True):
        fit = jc.learn.fit_pecnn(
            d.B_train[sub],
            d.A_train[sub],
            key,
            epochs=epochs,
            n_models=n_models,
            linear_skip=skip,
            progress=True,
        )
        times.append(fit.train_time_s)
        ens = fit.model
        e = errors(ens.predict(d.B_test), d.A_test)
        members = [
            errors(ens.member(i).predict(d.B_test), d.A_test)[0].mean() for i in range(ens.size)
        ]
        name = ("PECNN+skip" if skip else "PECNN") + label
        rows.append((name, e, (np.mean(members), np.std(members)), n_pairs))
    return rows, times


def fmt(name, scenario, n, e, members=None):
    t, r = e
    extra = f"   members {members[0]:.4f} +- {members[1]:.4f}" if members is not None else ""
    return (
        f"{name:<18} {scenario:<10} {n:>5}   {t.mean():.4f} +- {t.std():.4f}   "
        f"{r.mean():.5f} +- {r.std():.5f}{extra}"
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20 epochs, 2 members (smoke run)")
    ap.add_argument("--png", default="pecnn_table.png")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    epochs, n_models = (20, 2) if args.quick else (100, 5)
    key = jax.random.PRNGKey(args.seed)
    k_data, k_direct, k_net = jax.random.split(key, 3)

    results = []  # (name, scenario, n_pairs, (t_err, r_err), members or None)
    train_times = []
    t_start = time.perf_counter()
    for scenario, scale in (("nonrigid", 1.0), ("rigid", 0.0)):
        d = jc.sim.parallel_robot_dataset(k_data, nonrigid_scale=scale)
        n_tr = d.A_train.shape[0]
        for name, e in axxb_rows(d):
            results.append((name, scenario, n_tr, e, None))
        name, e = direct_row(d, k_direct)
        results.append((name, scenario, 0, e, None))
        results.append(
            ("simulator X", scenario, 0, errors(rigid_prediction(d.X, d.B_test), d.A_test), None)
        )
        sizes = (100, 300, 900) if scenario == "nonrigid" else (900,)
        for n in sizes:
            rows, times = pecnn_rows(d, k_net, min(n, n_tr), epochs, n_models)
            train_times += [(scenario, n, "skip" if i else "plain", t) for i, t in enumerate(times)]
            for name, e, members, n_used in rows:
                results.append((name, scenario, n_used, e, members))
    total = time.perf_counter() - t_start

    print()
    print(
        f"{'method':<18} {'errors':<10} {'pairs':>5}   {'translation mm':<18}   "
        f"{'rotation deg':<20}"
    )
    for name, scenario, n, e, members in results:
        print(fmt(name, scenario, n, e, members))
    print()
    for scenario, n, kind, t in train_times:
        print(
            f"training time ({scenario}, {n} pairs, {kind}, {epochs} epochs x {n_models} "
            f"members): {t:.1f} s"
        )
    print(f"total run time: {total:.1f} s (CPU: {jax.devices()[0].device_kind})")
    plot(results, args.png)


def plot(results, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("note: matplotlib is not installed; PNG plot skipped")
        return
    fig, ax = plt.subplots(figsize=(10, 4.5))
    labels = [f"{n}\n{s}" + (f"\n{p} pairs" if p else "") for n, s, p, _, _ in results]
    means = [e[0].mean() for _, _, _, e, _ in results]
    sds = [e[0].std() for _, _, _, e, _ in results]
    colors = ["tab:blue" if s == "nonrigid" else "tab:orange" for _, s, _, _, _ in results]
    ax.bar(range(len(results)), means, yerr=sds, color=colors, capsize=3)
    ax.set_xticks(range(len(results)), labels, fontsize=6)
    ax.set_yscale("log")
    ax.set_ylabel("translation error of predicted motion (mm)")
    ax.set_title(
        "Predicted robot motion vs truth on 100 held-out pairs (blue: non-rigid errors, "
        "orange: none)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    print(f"plot written to {path}")


if __name__ == "__main__":
    main()
