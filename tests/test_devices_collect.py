"""Collectors: interpolation against analytic trajectories, file formats, and an end-to-end
recording of the simulated robot, tracker and laser checked against the scene's ground truth."""

from __future__ import annotations

import json
from typing import NamedTuple

import numpy as np
import pytest

from jaxcal.devices import (
    ILD1700,
    PolarisTracker,
    Recorder,
    RobotPoseStream,
    collect_hand_eye,
    collect_laser,
    interpolate_poses,
    pair_poses,
    record,
    save_points,
    save_poses,
)
from jaxcal.devices.sim import ILD1700Simulator, PolarisSimulator, RobotSimulator, Scene


def rot_z(th: float) -> np.ndarray:
    c, s = np.cos(th), np.sin(th)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def trajectory(t: np.ndarray) -> np.ndarray:
    """Constant-rate rotation about z and linear translation: slerp/lerp reproduce it exactly."""
    T = np.tile(np.eye(4), (len(t), 1, 1))
    for k, tk in enumerate(t):
        T[k, :3, :3] = rot_z(0.8 * tk)
        T[k, :3, 3] = [10.0 + 50.0 * tk, -3.0 * tk, 7.0]
    return T


def test_interpolation_exact_on_constant_rate_motion() -> None:
    t = np.arange(0.0, 2.0, 0.01)
    at = np.array([0.005, 0.5, 0.7531, t[-1], t[-1] + 0.005, -0.1])
    ok, T = interpolate_poses(t, trajectory(t), at, max_gap_s=0.02)
    assert ok.tolist() == [True, True, True, True, False, False]  # nothing outside the samples
    np.testing.assert_allclose(T, trajectory(at[ok]), atol=1e-12)
    ok, T = interpolate_poses(
        t, trajectory(t), np.array([0.504, 0.506, 3.0]), method="nearest", max_gap_s=0.01
    )
    assert ok.tolist() == [True, True, False]
    np.testing.assert_allclose(T, trajectory(np.array([0.50, 0.51])), atol=1e-12)


def test_pair_poses_applies_latency() -> None:
    t_r = np.arange(0.0, 3.0, 0.004)
    t_c = np.arange(0.5, 2.5, 1 / 60)
    latency = 0.023
    truth = trajectory(t_c - latency)
    t, A, B = pair_poses(t_r, trajectory(t_r), t_c, truth, latency_s=latency)
    assert len(t) == len(t_c)
    np.testing.assert_allclose(A, B, atol=1e-12)


def test_file_formats(tmp_path) -> None:
    T = trajectory(np.array([0.0, 1.0, 4.0]))
    T[2, :3, :3] = np.diag([1.0, -1.0, -1.0])  # 180 deg about x: q = (0, 1, 0, 0), w >= 0
    save_poses(tmp_path / "p.csv", T, np.array([1.0, 2.0, 3.0]))
    lines = (tmp_path / "p.csv").read_text().splitlines()
    assert lines[0] == "t,x,y,z,qw,qx,qy,qz" and len(lines) == 4
    rows = np.loadtxt(tmp_path / "p.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(rows[:, 1:4], T[:, :3, 3])
    np.testing.assert_allclose(rows[1, 4:], [np.cos(0.4), 0, 0, np.sin(0.4)], atol=1e-15)
    np.testing.assert_allclose(rows[2, 4:], [0, 1, 0, 0], atol=1e-15)
    assert (rows[:, 4] >= 0).all()
    assert json.loads((tmp_path / "p.csv.meta.json").read_text())["unit"] == "mm"
    save_poses(tmp_path / "p.json", T)
    obj = json.loads((tmp_path / "p.json").read_text())
    assert obj["unit"] == "mm" and np.allclose(obj["poses"], T)
    save_points(tmp_path / "x.csv", np.array([[1.0, 2.0, 3.5]]))
    assert (tmp_path / "x.csv").read_text().splitlines() == ["x,y,z", "1,2,3.5"]


def test_recorded_robot_and_tracker_pair_to_scene_truth(tmp_path) -> None:
    scene = Scene(period_s=20.0)
    out = tmp_path / "cell.jsonl"
    with (
        RobotSimulator(rate_hz=250.0, scene=scene) as rsim,
        PolarisSimulator(scene=scene, occlusion_s=0.0) as psim,
    ):
        with (
            RobotPoseStream(rsim.path) as robot,
            PolarisTracker(psim.path, tools=[b"marker"], break_wait_s=0.0) as cam,
        ):
            with Recorder(out) as rec:
                counts = record([robot, cam], rec, duration_s=1.5)
    assert counts["robot"] > 200 and counts["polaris"] > 50
    for clock in ("host", "device"):
        n = collect_hand_eye(out, tmp_path / "robot.csv", tmp_path / "tracker.csv", clock=clock)
        assert n > 50
        err_t, err_r = hand_eye_errors(scene, tmp_path, n)
        print(
            f"\n[pairing, {clock} clock] {n} pairs, translation error median "
            f"{np.median(err_t):.3f} mm, "
            f"max {err_t.max():.3f} mm, rotation max {err_r.max():.4f} deg"
        )
        # Host-time jitter (a few ms at < 60 mm/s; more when the machine is busy) bounds the
        # disagreement on the host clock, so that is checked statistically; the devices' own clocks
        # remove it. A wrong pairing would be off by centimetres.
        if clock == "host":
            assert (
                np.median(err_t) < 1.0 and np.percentile(err_t, 90) < 3.0 and np.median(err_r) < 0.2
            )
        else:
            assert np.median(err_t) < 0.2 and err_t.max() < 0.5 and err_r.max() < 0.1


def hand_eye_errors(scene, tmp_path, n):
    A = np.loadtxt(tmp_path / "robot.csv", delimiter=",", skiprows=1)
    B = np.loadtxt(tmp_path / "tracker.csv", delimiter=",", skiprows=1)
    assert A.shape == B.shape == (n, 8) and (A[:, 0] == B[:, 0]).all()
    from jaxcal.devices import pose_from_quaternion

    TA, TB = pose_from_quaternion(A[:, 4:], A[:, 1:4]), pose_from_quaternion(B[:, 4:], B[:, 1:4])
    # The cell's truth: T_cam_tool = T_cam_base T_base_flange X.
    pred = scene.T_cam_base @ TA @ scene.T_flange_marker
    err_t = np.linalg.norm(pred[:, :3, 3] - TB[:, :3, 3], axis=1)
    cos = (np.einsum("nij,nij->n", pred[:, :3, :3], TB[:, :3, :3]) - 1) / 2
    return err_t, np.degrees(np.arccos(np.clip(cos, -1, 1)))


def test_recorded_robot_and_laser_hit_the_table(tmp_path) -> None:
    scene = Scene(period_s=20.0)
    out = tmp_path / "laser.jsonl"
    with (
        RobotSimulator(rate_hz=250.0, scene=scene) as rsim,
        ILD1700Simulator(rate_hz=500.0, scene=scene) as lsim,
    ):
        with RobotPoseStream(rsim.path) as robot, ILD1700(lsim.path, sample_rate_hz=500.0) as laser:
            with Recorder(out) as rec:
                record([robot, laser], rec, duration_s=1.2)
    n = collect_laser(
        out,
        tmp_path / "poses.csv",
        tmp_path / "points.csv",
        T_flange_laser=scene.T_flange_laser,
        offset_mm=scene.laser_offset_mm,
        clock="device",
    )
    assert n > 300
    P = np.loadtxt(tmp_path / "points.csv", delimiter=",", skiprows=1)
    # Every laser point lies on the table z = 0, up to ILD quantisation (~3 um) and what remains of
    # the time-stamp jitter (readings back-dated at the sample rate, robot on its own clock).
    dz = np.abs(P[:, 2] - scene.table_z_mm)
    print(f"\n[laser] {n} pairs, |z| median {np.median(dz):.4f} mm, max {dz.max():.4f} mm")
    assert np.median(dz) < 0.1 and np.percentile(dz, 95) < 0.5
    n2 = collect_laser(out, tmp_path / "p2.csv", tmp_path / "q2.csv", clock="device")
    Q = np.loadtxt(tmp_path / "q2.csv", delimiter=",", skiprows=1)
    assert n2 == n and np.allclose(Q[:, :2], 0) and (Q[:, 2] >= 0).all() and (Q[:, 2] <= 50.5).all()


def test_files_read_back_by_jaxcal_io(tmp_path) -> None:
    io = pytest.importorskip("jaxcal.io")
    if not hasattr(io, "load_poses"):
        pytest.skip("jaxcal.io.load_poses not available")
    t = np.array([0.0, 0.5, 1.0])
    T = trajectory(t)
    for name in ("p.csv", "p.json"):
        save_poses(tmp_path / name, T, t)
        s = io.load_poses(tmp_path / name, unit="mm")
        np.testing.assert_allclose(s.T, T, atol=1e-12)
        np.testing.assert_allclose(s.t, t)
        assert s.unit == "mm"


def eye_to_hand_problem(n: int, seed: int = 3) -> FakeProblem:
    """The fields of a ``jaxcal.sim.hand_eye_problem(..., setup="eye_to_hand")``, in metres, built
    with numpy (compiling the JAX generator would take longer than this whole test)."""
    from jaxcal.devices import euler_to_matrix

    rng = np.random.default_rng(seed)

    def pose(t, abc):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = euler_to_matrix(*abc), t
        return T

    X = pose([0.2, -0.1, 1.5], [170, -5, 100])  # T_base_cam
    Y = pose([0.01, 0.02, 0.09], [10, 20, 30])  # T_gripper_target
    G = np.array(
        [
            pose(
                rng.uniform([0.3, -0.3, 0.2], [0.7, 0.3, 0.6]),
                rng.uniform(-40, 40, 3) + [0, 0, 180],
            )
            for _ in range(n)
        ]
    )
    C = np.linalg.inv(X) @ G @ Y
    return FakeProblem(G, C, X, Y, G, C)


class FakeProblem(NamedTuple):
    T_base_gripper: np.ndarray
    T_cam_target: np.ndarray
    X: np.ndarray
    Y: np.ndarray
    T_base_gripper_true: np.ndarray
    T_cam_target_true: np.ndarray


def test_scene_from_hand_eye_problem_checks_setup() -> None:
    p = eye_to_hand_problem(3)
    scene = Scene.from_hand_eye_problem(p, dwell_s=1.0, move_s=1.0)
    np.testing.assert_allclose(scene.stations[:, :3, 3], p.T_base_gripper_true[:, :3, 3] * 1000)
    t0 = 3 * 2.0 * 1000  # a multiple of the tour's period: the start of station 0
    assert (
        scene.station_at(t0 + 0.5) == 0
        and scene.station_at(t0 + 1.5) is None
        and scene.station_at(t0 + 2.5) == 1
    )
    np.testing.assert_allclose(
        scene.T_cam_marker(t0 + 0.5)[:3, 3], p.T_cam_target_true[0, :3, 3] * 1000, atol=1e-9
    )
    swapped = p._replace(Y=np.linalg.inv(p.Y))  # not an eye-to-hand problem any more
    with pytest.raises(ValueError, match="eye_to_hand"):
        Scene.from_hand_eye_problem(swapped)


def test_station_tour_collects_one_pair_per_station(tmp_path) -> None:
    scene = Scene.from_hand_eye_problem(eye_to_hand_problem(5), dwell_s=0.35, move_s=0.15)
    out = tmp_path / "tour.jsonl"
    with (
        RobotSimulator(rate_hz=250.0, scene=scene) as rsim,
        PolarisSimulator(scene=scene, occlusion_s=0.0) as psim,
    ):
        with (
            RobotPoseStream(rsim.path) as robot,
            PolarisTracker(psim.path, tools=[b"marker"], break_wait_s=0.0) as cam,
        ):
            with Recorder(out) as rec:
                record([robot, cam], rec, duration_s=2.7)
    n = collect_hand_eye(
        out,
        tmp_path / "robot.csv",
        tmp_path / "tracker.csv",
        stations=True,
        min_station_s=0.15,
        clock="device",
    )
    assert 3 <= n <= 6  # 5 stations in 2.5 s; the first and last stays may be cut short
    A = np.loadtxt(tmp_path / "robot.csv", delimiter=",", skiprows=1, ndmin=2)
    B = np.loadtxt(tmp_path / "tracker.csv", delimiter=",", skiprows=1, ndmin=2)
    from jaxcal.devices import pose_from_quaternion

    TA, TB = pose_from_quaternion(A[:, 4:], A[:, 1:4]), pose_from_quaternion(B[:, 4:], B[:, 1:4])
    # Each station is one of the problem's, and the tracker pose is the truth for it (to the wire's
    # resolution: 1e-4 mm and deg on the robot line, float32 in BX).
    G = scene.stations
    for Ta, Tb in zip(TA, TB, strict=False):
        k = int(np.argmin(np.linalg.norm(G[:, :3, 3] - Ta[:3, 3], axis=1)))
        np.testing.assert_allclose(Ta, G[k], atol=1e-3)
        np.testing.assert_allclose(Tb, scene.T_cam_base @ G[k] @ scene.T_flange_marker, atol=2e-3)
    assert len({int(np.argmin(np.linalg.norm(G[:, :3, 3] - Ta[:3, 3], axis=1))) for Ta in TA}) >= 3
