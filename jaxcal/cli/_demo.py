"""``jaxcal demo``: a simulated eye-in-hand calibration solved with every method, and the real ETH
robot-arm data set calibrated with time alignment; results with 1-sigma and a PNG of residuals."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis", "lm")


def _ethz_dir() -> Path | None:
    # The data ship beside the project (../shared/data); a user may point JAXCAL_DATA there.
    import os

    candidates = [os.environ.get("JAXCAL_DATA", "")]
    here = Path(__file__).resolve()
    candidates += [str(p / "shared" / "data") for p in here.parents]
    for c in candidates:
        d = Path(c) / "ethz-asl" if c else None
        if d is not None and (d / "robot_arm_complete_bag_color_and_ir_target_ir.csv").exists():
            return d
    return None


def simulated(plot: str | None = None) -> None:
    import jax

    import jaxcal as jc
    from jaxcal.lie import se3

    sigma_rot, sigma_t = np.radians(0.1), 0.5  # camera pose noise: 0.1 deg, 0.5 mm
    prob = jc.sim.hand_eye_problem(
        jax.random.PRNGKey(2026),
        n_poses=20,
        rotation_noise=sigma_rot,
        translation_noise=sigma_t,
        scale=1000.0,
    )  # mm
    print("== simulated eye-in-hand cell: 20 stations, camera noise 0.1 deg / 0.5 mm (1-sigma) ==")
    print(
        f"{'method':<11} {'rot err (deg)':>14} {'trans err (mm)':>15} "
        f"{'1-sigma rot (deg)':>18} {'1-sigma trans (mm)':>19} {'time (s)':>9}"
    )
    results = {}
    for method in METHODS:
        t0 = time.perf_counter()
        r = jc.hand_eye(prob.T_base_gripper, prob.T_cam_target, method=method, unit="mm")
        dt = time.perf_counter() - t0
        ang, dist = se3.distance(prob.X, r.X)
        std = np.asarray(r.std)
        s_rot = np.degrees(np.linalg.norm(std[:3])) if np.all(np.isfinite(std)) else float("nan")
        s_t = np.linalg.norm(std[3:]) if np.all(np.isfinite(std)) else float("nan")
        print(
            f"{method:<11} {np.degrees(float(ang)):14.4f} {float(dist):15.4f} "
            f"{s_rot:18.4f} {s_t:19.4f} {dt:9.2f}"
        )
        results[method] = r
    print(
        "(time includes compilation on first use; 1-sigma is the norm over the 3 axes, "
        "closed forms report none)"
    )
    print()
    print("maximum-likelihood (lm) result:")
    print(results["lm"].summary())
    if plot:
        from ..plot import plot_hand_eye_residuals

        plot_hand_eye_residuals(
            prob.T_base_gripper,
            prob.T_cam_target,
            results["lm"],
            plot,
            unit="mm",
            title="simulated eye-in-hand: residuals per station (lm)",
        )
        print(f"residual plot: {plot}")


def real_ethz(plot: str | None = None) -> None:
    import jaxcal as jc

    d = _ethz_dir()
    print()
    print("== real data: ETH ASL robot arm with an SR300 camera (Furrer et al. FSR 2017, BSD-3) ==")
    if d is None:
        print("data set not found (set JAXCAL_DATA to the folder holding ethz-asl/); skipped")
        return
    robot = jc.io.load_ethz(
        d / "robot_arm_complete_bag_color_and_ir_base_link_sr300_hinge.csv"
    )  # T_B_H
    cam = jc.io.load_ethz(d / "robot_arm_complete_bag_color_and_ir_target_ir.csv")  # T_W_E
    cam = jc.io.PoseSeries(np.linalg.inv(cam.T), cam.t, cam.unit, cam.source)  # -> T_cam_target
    aligned = jc.io.align_streams(robot, cam)
    idx = np.sort(jc.io.select_spread_poses(aligned.T_a, 60))
    G, C = aligned.T_a[idx], aligned.T_b[idx]
    print(
        f"robot {len(robot)} poses at ~{1 / np.median(np.diff(robot.t)):.0f} Hz, camera "
        f"{len(cam)} at "
        f"~{1 / np.median(np.diff(cam.t)):.0f} Hz; estimated time offset "
        f"{aligned.offset * 1e3:.1f} ms; "
        f"{len(aligned.t)} paired stamps, {len(idx)} well-spread stations used"
    )
    r = jc.hand_eye(G, C, method="lm", robust="huber", unit="m")
    print(r.summary())
    if plot:
        from ..plot import plot_hand_eye_residuals

        plot_hand_eye_residuals(
            G, C, r, plot, unit="m", title="ETH robot arm: residuals per station (lm, huber)"
        )
        print(f"residual plot: {plot}")


def run_demo(plot: str | None = "jaxcal_demo_residuals.png", real: bool = True) -> int:
    t0 = time.perf_counter()
    simulated(plot)
    if real:
        real_plot = (
            None if plot is None else str(Path(plot).with_name(Path(plot).stem + "_ethz.png"))
        )
        real_ethz(real_plot)
    print(f"\ndemo finished in {time.perf_counter() - t0:.1f} s")
    return 0
