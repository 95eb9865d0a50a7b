"""D-optimal pose-set design for eye-in-hand calibration on a simulated UR5.

From 400 candidate joint configurations where the flange camera sees the target, choose 8 that
maximise log det of the predicted information (greedy + exchange), refine them in joint space
(jaxopt L-BFGS-B inside the joint limits), then compare REAL calibration errors over Monte-Carlo
trials against random 8-pose sets from the same candidates, and draw the three error
distributions (writes pose_design.png).

    python examples/pose_design.py [--trials 500] [--plot pose_design.png]
"""

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import jaxcal as jc
from jaxcal.lie import se3

SIGMA_ROT, SIGMA_T = np.radians(0.1), 0.5e-3  # camera pose noise: 0.1 deg, 0.5 mm (metres)


def scene(key, n_candidates=400):
    """UR5 with a camera on the flange and a target 0.45 m in front of the arm."""
    arm = jc.sim.ur5()
    X = se3.exp(jnp.array([0.05, -0.03, 0.1, 0.02, -0.01, 0.05]))  # T_flange_cam
    Y = se3.from_rt(jnp.eye(3), jnp.array([0.0, -0.45, 0.0]))  # T_base_target
    q = jc.sim.random_joint_configurations(key, arm, 20 * n_candidates)
    C = se3.inverse(arm.forward(q) @ X) @ Y  # T_cam_target
    # Visible: target 0.2-0.8 m in front of the camera, within 35 deg of its optical axis.
    t = C[:, :3, 3]
    dist = jnp.linalg.norm(t, axis=-1)
    visible = (
        (t[:, 2] > 0) & (dist > 0.2) & (dist < 0.8) & (t[:, 2] / dist > jnp.cos(jnp.radians(35.0)))
    )
    q = q[np.flatnonzero(np.asarray(visible))[:n_candidates]]
    return arm, X, Y, q


def design(arm, X, Y, q, k):
    J = jc.study.hand_eye_pose_jacobians(arm.forward(q), X, Y, SIGMA_ROT, SIGMA_T)
    sel = jc.study.select_poses(J, k)

    def jac1(qi):
        return jc.study.hand_eye_pose_jacobians(arm.forward(qi)[None], X, Y, SIGMA_ROT, SIGMA_T)[0]

    q_ref, start, end = jc.study.refine_design(
        q[sel.indices], jac1, arm.joint_lower, arm.joint_upper, maxiter=30
    )
    return sel, q_ref, start, end


def real_errors(arm, X, Y, q_sets, key):
    """Rotation (deg) and translation (mm) errors of hand_eye LM, one per pose set (trial)."""
    G = arm.forward(q_sets)  # (T, k, 4, 4)
    C = se3.inverse(G @ X) @ Y
    ang, dist = jax.jit(jax.vmap(lambda g, c, k: _one_error(g, c, k, X)))(
        G, C, jax.random.split(key, len(q_sets))
    )
    return np.degrees(np.asarray(ang)), 1e3 * np.asarray(dist)


def plot(rows, path, k):
    """Histograms of the rotation and translation errors of each pose-set design (PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4))
    FigureCanvasAgg(fig)
    for ax, (i, label) in zip(
        fig.subplots(1, 2),
        ((0, "rotation error (deg)"), (1, "translation error (mm)")),
        strict=False,
    ):
        hi = max(np.quantile(v[i], 0.99) for v in rows.values())
        bins = np.linspace(0.0, hi, 40)
        for name, v in rows.items():
            ax.hist(
                v[i],
                bins=bins,
                histtype="step",
                linewidth=1.5,
                label=f"{name} (median {np.median(v[i]):.3g})",
            )
        ax.set_xlabel(label)
        ax.set_ylabel("trials")
        ax.legend(fontsize=8)
    fig.suptitle(f"eye-in-hand calibration errors with {k} poses: random vs D-optimal sets")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def _one_error(G, C_true, key, X):
    C = jc.sim.add_pose_noise(key, C_true, SIGMA_ROT, SIGMA_T)
    r = jc.hand_eye(G, C, method="lm")
    return se3.distance(r.X, X)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument("-k", type=int, default=8)
    ap.add_argument("--plot", default="pose_design.png", help="PNG of the error distributions")
    args = ap.parse_args()
    arm, X, Y, q = scene(jax.random.PRNGKey(0))
    sel, q_ref, start, end = design(arm, X, Y, q, args.k)
    print(
        f"{len(q)} visible candidates; D-optimal {args.k}-set log det {sel.log_det:.2f} "
        f"({sel.exchanges} exchanges); joint-space refinement {start:.2f} -> {end:.2f}"
    )
    C_ref = se3.inverse(arm.forward(q_ref) @ X) @ Y
    t = np.asarray(C_ref[:, :3, 3])
    seen = (t[:, 2] > 0) & (t[:, 2] / np.linalg.norm(t, axis=-1) > np.cos(np.radians(35.0)))
    print(
        f"refined poses with the target still in the 35 deg view cone: {seen.sum()}/{len(seen)} "
        "(the refinement enforces joint limits only, not visibility: check before using them)"
    )
    rng = np.random.default_rng(1)
    rand_sets = q[np.stack([rng.choice(len(q), args.k, replace=False) for _ in range(args.trials)])]
    key = jax.random.PRNGKey(2)
    rows = {
        "random": real_errors(arm, X, Y, rand_sets, key),
        "D-optimal": real_errors(
            arm, X, Y, jnp.broadcast_to(q[sel.indices], (args.trials, args.k, 6)), key
        ),
        "D-opt + refined": real_errors(
            arm, X, Y, jnp.broadcast_to(q_ref, (args.trials, args.k, 6)), key
        ),
    }
    medians = {name: (np.median(r), np.median(t)) for name, (r, t) in rows.items()}
    print(f"{'pose set':<16} {'median rot err (deg)':>21} {'median trans err (mm)':>22}")
    for name, (r, t) in medians.items():
        print(f"{name:<16} {r:21.4f} {t:22.4f}")
    r0, t0 = medians["random"]
    for name in ("D-optimal", "D-opt + refined"):
        r, t = medians[name]
        print(f"error ratio {name} / random: rotation {r / r0:.3f}, translation {t / t0:.3f}")
    if args.plot:
        plot(rows, args.plot, args.k)
        print(f"error distributions: {args.plot}")


if __name__ == "__main__":
    main()
