"""Seed 001 in simulation: the tool's marker frame calibrated by probing two V-grooves (SVD and ODR)
versus hand-eye AX=XB on the same robot and tracker, judged as in the seed by how well each predicts
the marker's motion over 20 held-out robot motions.

Setup (millimetres): a robot carries a tool whose groove frame is known from CAD in the flange frame
(``T_flange_tool``); a tracked marker is glued to the tool at an unknown ``T_marker_tool``. The
quantity of interest is ``X = T_flange_marker``:
- groove methods: the robot holds still, a pivot-calibrated tracked probe traces the tool's X and Y
  grooves and touches its origin, giving ``T_marker_tool``; then ``X = T_flange_tool @
  inv(T_marker_tool)``;
- AX=XB: ``jc.hand_eye`` (maximum likelihood ``"lm"``) on 15 robot stations and marker poses.
Evaluation: for held-out motions ``A = inv(G_k) G_k+1`` the predicted marker motion ``inv(X) A X``
is compared with the measured one ``inv(M_k) M_k+1`` (rotation deg, translation mm). The row
"truth" uses the true X: the floor set by the tracker noise itself.

Run: ``.venv/bin/python examples/groove_vs_handeye.py [--reps 20] [--out groove_vs_handeye.png]``.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import jaxcal as jc
from jaxcal.lie import se3, so3

# Tracker (Polaris-like): position noise larger along the viewing axis, 3-D RMS about 0.25 mm.
LATERAL, DEPTH, ROT = 0.10, 0.20, np.radians(0.1)
N_CAL, N_HELD = 15, 21  # calibration stations; held-out poses (20 motions)


def _pose(rotvec, t):
    return se3.from_rt(
        so3.exp_matrix(jnp.asarray(rotvec, jnp.float64)), jnp.asarray(t, jnp.float64)
    )


T_FLANGE_TOOL = _pose([0.0, 0.0, 0.3], [0.0, 0.0, 120.0])  # CAD: groove frame in the flange frame
T_MARKER_TOOL = _pose(
    [0.3, -0.5, 0.9], [-40.0, 25.0, -60.0]
)  # unknown: the marker glued on the tool
X_TRUE = T_FLANGE_TOOL @ se3.inverse(T_MARKER_TOOL)  # T_flange_marker
T_BASE_CAM = _pose([np.pi, 0.0, 0.0], [600.0, 0.0, 1500.0])  # tracker above the cell, looking down
TIP = jnp.array([0.3, -0.4, 150.0])  # probe tip in the probe's marker frame


def robot_poses(key, n):
    """Flange poses in a 300 mm box under the tracker, tilted up to 35 degrees."""
    R0 = jnp.diag(jnp.array([1.0, -1.0, -1.0]))  # flange z down... tool facing the tracker
    return jc.sim.random_poses_in_box(
        key,
        n,
        [600.0, 0.0, 500.0],
        [150.0, 150.0, 100.0],
        np.radians(35),
        se3.from_rt(R0, jnp.zeros(3)),
    )


def track(key, T_cam_marker):
    return jc.sim.tracker_noise(key, T_cam_marker, LATERAL, DEPTH, ROT)


def motion_errors(X, G, M):
    """Rotation (deg) and translation (mm) errors of predicted vs measured marker motions."""
    A = se3.inverse(G[:-1]) @ G[1:]
    B = se3.inverse(M[:-1]) @ M[1:]
    B_hat = se3.inverse(X) @ A @ X
    ang, dist = se3.distance(B_hat, B)
    return np.degrees(np.asarray(ang)), np.asarray(dist)


def one_trial(key):
    ks = jax.random.split(key, 8)
    cam_T = se3.inverse(T_BASE_CAM)
    # hand-eye data: robot stations and tracked marker poses
    G_cal = robot_poses(ks[0], N_CAL)
    M_cal = track(ks[1], cam_T @ G_cal @ X_TRUE)
    # held-out motions for the evaluation (same for every method)
    G_held = robot_poses(ks[2], N_HELD)
    M_held = track(ks[3], cam_T @ G_held @ X_TRUE)
    # groove session: robot at its first station, probe pivot-calibrated, then tracing the grooves
    T_cam_marker = cam_T @ G_cal[0] @ X_TRUE
    piv_T = track(
        ks[4], jc.sim.pivot_poses(ks[5], TIP, jnp.array([650.0, 50.0, 1100.0]), n=40, max_angle=0.5)
    )
    tip = jc.pivot_calibration(piv_T).tip
    s = jc.sim.groove_probe_session(
        ks[6],
        T_cam_marker,
        T_MARKER_TOOL,
        TIP,
        n_per_groove=25,
        length=40.0,
        n_origin=5,
        n_marker=20,
        trans_noise_rms=0.0,
    )
    k7 = jax.random.split(ks[7], 4)

    def noisy(k, T):
        return track(k, T)

    Tx, Ty, To, Tm = (
        noisy(k, T)
        for k, T in zip(
            k7,
            (s.T_cam_probe_x, s.T_cam_probe_y, s.T_cam_probe_origin, s.T_cam_marker),
            strict=False,
        )
    )
    out = {}
    for m in ("svd", "odr"):
        f = jc.tool_frame_from_probe(Tx, Ty, To, Tm, tip, method=m)
        out[f"groove {m.upper()}"] = T_FLANGE_TOOL @ se3.inverse(f.T)
    r = jc.hand_eye(G_cal, se3.inverse(M_cal), setup="eye_in_hand", method="lm")
    out["AX=XB (hand_eye lm)"] = r.X
    out["truth (noise floor)"] = X_TRUE
    rows = {}
    for name, X in out.items():
        ang, dist = se3.distance(X, X_TRUE)
        e_rot, e_tr = motion_errors(X, G_held, M_held)
        rows[name] = (float(np.degrees(ang)), float(dist), e_rot, e_tr)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20, help="independent simulated sessions")
    ap.add_argument("--out", default="groove_vs_handeye.png", help="PNG plot path")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.reps)
    results = [one_trial(k) for k in keys]
    names = list(results[0])
    print(
        f"{args.reps} simulated sessions; tracker noise lateral {LATERAL} mm, depth {DEPTH} mm, "
        f"rotation {np.degrees(ROT):.2f} deg (1-sigma per axis); {N_CAL} hand-eye stations; "
        f"{N_HELD - 1} held-out motions each"
    )
    hdr = (
        f"{'method':<22} {'|X err| deg':>12} {'|X err| mm':>11}   "
        f"{'held-out rot deg':>18} {'held-out trans mm':>18}"
    )
    print(hdr)
    print("-" * len(hdr))
    per = {}
    for n in names:
        xr = np.array([r[n][0] for r in results])
        xt = np.array([r[n][1] for r in results])
        er = np.concatenate([r[n][2] for r in results])
        et = np.concatenate([r[n][3] for r in results])
        per[n] = (er, et)
        print(
            f"{n:<22} {xr.mean():12.3f} {xt.mean():11.3f}   {er.mean():9.3f} ± {er.std():5.3f}"
            f"   {et.mean():9.3f} ± {et.std():5.3f}"
        )
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        for a, k, lab in ((ax[0], 1, "translation error (mm)"), (ax[1], 0, "rotation error (deg)")):
            a.boxplot([per[n][k] for n in names], showfliers=False)
            a.set_xticks(
                range(1, len(names) + 1), [n.replace(" (", "\n(") for n in names], fontsize=8
            )
            a.set_ylabel(lab)
            a.set_title("predicted vs measured marker motion")
        fig.tight_layout()
        fig.savefig(args.out, dpi=120)
        print(f"plot: {args.out}")
    except ImportError:
        print("matplotlib not installed: no plot")


if __name__ == "__main__":
    main()
