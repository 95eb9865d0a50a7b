"""``jaxcal calibrate robot-world`` and ``jaxcal calibrate axbycz`` end to end (subprocess) on pose
files generated from ``jc.sim`` cells with known ground truth, plus the report helpers in process.

Each subprocess pays JAX start-up and compilation: the two solving calls run side by side, and all
calls share a persistent compilation cache in a temporary folder of this module, so the failing
robot-world call (same shapes) reuses the first one's compiled solver.
"""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.cli import _calibrate_cells as cells
from jaxcal.handeye._result import CalibrationResult
from jaxcal.lie import se3
from jaxcal.plot import plot_calibration

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
N = 12


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    e = dict(os.environ)
    e["JAX_COMPILATION_CACHE_DIR"] = str(tmp_path_factory.mktemp("jax_cache"))
    e["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    return e


def _cmd(*args):
    return [sys.executable, "-m", "jaxcal", "calibrate", *args]


def run(env, *args, timeout=300):
    return subprocess.run(
        _cmd(*args), cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout
    )


def finish(proc: subprocess.Popen, timeout=300) -> subprocess.CompletedProcess:
    out, err = proc.communicate(timeout=timeout)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.fixture(scope="module")
def rw(tmp_path_factory):
    d = tmp_path_factory.mktemp("robot_world")
    cell = jc.sim.robot_world_cell(
        jax.random.PRNGKey(11), N, noise_rotation=np.radians(0.05), noise_translation=0.2
    )
    jc.io.save_poses(d / "robot.csv", np.asarray(cell.T_base_gripper), unit="mm")
    jc.io.save_poses(d / "camera.csv", np.asarray(cell.T_cam_world), unit="mm")
    return d, cell


@pytest.fixture(scope="module")
def ab(tmp_path_factory):
    d = tmp_path_factory.mktemp("axbycz")
    cell = jc.sim.multi_robot_cell(
        jax.random.PRNGKey(12), N, noise_rotation=np.radians(0.05), noise_translation=0.2
    )
    for k in "ABC":
        jc.io.save_poses(d / f"{k}.csv", np.asarray(getattr(cell, k)), unit="mm")
    return d, cell


@pytest.fixture(scope="module")
def solved(rw, ab, env):
    """Both solving commands, started together (each is mostly single-threaded compilation)."""
    # robot-world estimates the noise from the residuals; axbycz is told it (and compiles less so).
    d = rw[0]
    rw_cmd = _cmd(
        "robot-world",
        "--robot",
        str(d / "robot.csv"),
        "--sensor",
        str(d / "camera.csv"),
        "--unit",
        "mm",
        "--json",
        str(d / "result.json"),
        "--plot",
        str(d / "result.png"),
    )
    e, cell = ab
    noise = [str(np.degrees(cell.noise_rotation)), str(cell.noise_translation)]
    ab_cmd = _cmd(
        "axbycz",
        "--A",
        str(e / "A.csv"),
        "--B",
        str(e / "B.csv"),
        "--C",
        str(e / "C.csv"),
        "--unit",
        "mm",
        "--noise",
        *noise,
        "--json",
        str(e / "result.json"),
    )
    procs = {
        k: subprocess.Popen(
            c, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for k, c in (("robot-world", rw_cmd), ("axbycz", ab_cmd))
    }
    done = {}
    yield lambda k: done.setdefault(k, finish(procs[k]))
    for p in procs.values():
        if p.poll() is None:
            p.kill()
            p.wait()


def _within_5_sigma(doc, truth):
    """Each unknown's right-perturbation error ``Log(T_true^-1 T_est)`` per component within 5
    sigma, and the sigma themselves small (a huge sigma would make the first check empty)."""
    std = np.asarray(doc["std"], float)
    for k, (name, T_true) in enumerate(truth.items()):
        err = np.asarray(se3.log(se3.inverse(np.asarray(T_true)) @ np.asarray(doc[name])))
        s = std[6 * k : 6 * k + 6]
        assert np.all(np.abs(err) < 5 * s), (name, err / s)
        assert np.all(np.degrees(s[:3]) < 0.1) and np.all(s[3:] < 1.0), (
            name,
            s,
        )  # noise 0.05 deg / 0.2 mm


def test_robot_world_json_matches_truth_and_plot(rw, solved):
    d, cell = rw
    out, png = d / "result.json", d / "result.png"
    proc = solved("robot-world")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "X = T_gripper_cam, Y = T_base_world" in proc.stdout
    assert "status: ok" in proc.stdout and "1-sigma translation (mm" in proc.stdout
    assert "measurements used: 12" in proc.stdout and "warning" not in proc.stdout
    doc = json.loads(out.read_text())
    assert (
        doc["status"] == "ok"
        and doc["method"] == "lm"
        and doc["unit"] == "mm"
        and doc["noise"] is None
    )
    assert (
        doc["frames"] == {"X": "T_gripper_cam", "Y": "T_base_world"}
        and doc["setup"] == "eye-in-hand"
    )
    assert doc["num_measurements"] == N and len(doc["residuals_rotation_deg"]) == N
    assert np.asarray(doc["covariance"]).shape == (12, 12) and len(doc["std"]) == 12
    _within_5_sigma(doc, {"X": cell.X, "Y": cell.Y})
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_robot_world_degenerate_data_fails_with_one_line(rw, solved, env, tmp_path):
    d, cell = rw
    solved("robot-world")  # its compiled solver is in the cache now
    # Every gripper rotation about the base z axis: X and Y are not determined.
    th = np.linspace(0.2, 2.4, N)
    G = np.tile(np.eye(4), (N, 1, 1))
    G[:, 0, 0], G[:, 0, 1], G[:, 1, 0], G[:, 1, 1] = np.cos(th), -np.sin(th), np.sin(th), np.cos(th)
    G[:, :3, 3] = np.random.default_rng(0).uniform(-300, 300, (N, 3))
    C = np.linalg.inv(np.asarray(cell.X)) @ np.linalg.inv(G) @ np.asarray(cell.Y)
    jc.io.save_poses(tmp_path / "robot.csv", G, unit="mm")
    jc.io.save_poses(tmp_path / "camera.csv", C, unit="mm")
    proc = run(
        env,
        "robot-world",
        "--robot",
        str(tmp_path / "robot.csv"),
        "--sensor",
        str(tmp_path / "camera.csv"),
        "--unit",
        "mm",
        "--json",
        str(tmp_path / "r.json"),
    )
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "degenerate data" in lines[0] and "single axis" in lines[0], (
        proc.stderr[-2000:]
    )
    assert not (tmp_path / "r.json").exists()


def test_axbycz_json_matches_truth(ab, solved):
    d, cell = ab
    out = d / "result.json"
    proc = solved("axbycz")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "X = T_flange1_sensor, Y = T_base1_base2, Z = T_flange2_marker" in proc.stdout
    assert (
        "Z =" in proc.stdout
        and "rank(J^T J): 18 of 18" in proc.stdout
        and "warning" not in proc.stdout
    )
    doc = json.loads(out.read_text())
    assert doc["status"] == "ok" and doc["unit"] == "mm"
    assert doc["noise"] == {"rotation_deg": pytest.approx(0.05), "translation": pytest.approx(0.2)}
    assert np.asarray(doc["covariance"]).shape == (18, 18)
    _within_5_sigma(doc, {"X": cell.X, "Y": cell.Y, "Z": cell.Z})


def test_axbycz_bad_file_names_the_line(ab, env, tmp_path):
    d, _ = ab
    lines = (d / "B.csv").read_text().splitlines()
    row = lines[4].split(",")
    row[1] = "1.2.3"
    lines[4] = ",".join(row)
    bad = tmp_path / "B_bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    proc = run(env, "axbycz", "--A", str(d / "A.csv"), "--B", str(bad), "--C", str(d / "C.csv"))
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines() == [
        f"jaxcal calibrate: error: {bad}: line 5, column y: not a number: '1.2.3'"
    ]


def test_help_explains_frames(env):
    proc = run(env, "robot-world", "--help")
    assert proc.returncode == 0
    for s in (
        "T_base_gripper",
        "T_cam_world",
        "X = T_gripper_cam, Y = T_base_world",
        "eye-to-hand",
        "T_a_b",
    ):
        assert s in proc.stdout, s
    proc = run(env, "axbycz", "--help")
    assert proc.returncode == 0
    for s in (
        "T_base1_flange1",
        "T_sensor_marker",
        "T_base2_flange2",
        "X = T_flange1_sensor",
        "Y = T_base1_base2",
        "Z = T_flange2_marker",
    ):
        assert s in proc.stdout, s


# --- in process: residual conventions against ground truth, warnings, the plot
# ---------------------


def test_residuals_vanish_at_the_truth(rw, ab):
    _, c = rw
    ang, dist = cells.robot_world_residuals(c.T_base_gripper, c.T_cam_world_true, c.X, c.Y)
    assert ang.shape == (N,) and np.max(ang) < 1e-9 and np.max(dist) < 1e-9
    ang, dist = cells.robot_world_residuals(c.T_base_gripper, c.T_cam_world, c.X, c.Y)
    assert np.max(ang) > 1e-4  # the noisy measurements do not fit exactly
    _, m = ab
    ang, dist = cells.axbycz_residuals(m.A, m.B_true, m.C, m.X, m.Y, m.Z)
    assert ang.shape == (N,) and np.max(ang) < 1e-9 and np.max(dist) < 1e-8
    # eye-to-hand: the gripper poses enter inverted (the sim's eye-to-hand cell is the inverse of
    # this one)
    ang, dist = cells.robot_world_residuals(
        np.linalg.inv(c.T_base_gripper), c.T_cam_world_true, c.X, c.Y, "eye_to_hand"
    )
    assert np.max(ang) < 1e-9 and np.max(dist) < 1e-9
    # the numpy pose distance is se3.distance
    ang, dist = cells.pose_distance(c.T_cam_world, c.T_cam_world_true)
    ang_ref, dist_ref = se3.distance(c.T_cam_world, c.T_cam_world_true)
    np.testing.assert_allclose(ang, ang_ref, rtol=1e-9)
    np.testing.assert_allclose(dist, dist_ref, rtol=1e-12)


def _result(std, condition=30.0, n=N, code=0, unknowns=2):
    p = 6 * unknowns
    eye = np.eye(4)
    std = np.asarray(std, float)
    return CalibrationResult(
        X=eye,
        Y=eye if unknowns > 1 else None,
        Z=eye if unknowns > 2 else None,
        covariance=np.diag(std**2),
        std=std,
        residual_rms_rotation=np.array(1e-3),
        residual_rms_translation=np.array(0.3),
        rank=np.array(p),
        condition=np.array(condition),
        noise_variance=np.array(1.0),
        num_steps=np.array(5),
        num_used=np.array(n),
        num_rejected=np.array(0),
        inliers=np.ones(n, bool),
        status_code=np.array(code),
        method="lm",
        unit="mm",
    )


def test_warnings_name_the_weak_direction_and_too_large_residuals():
    std = np.r_[1e-3, 1e-3, 1e-3, 0.2, 0.2, 0.2, 1e-3, 1e-3, 1e-3, 0.2, 9.0, 0.2]
    small = (np.full(N, np.radians(0.05)), np.full(N, 0.3))
    assert cells.cell_warnings(_result(std), small, (0.05, 0.2), "mm") == []
    w = cells.cell_warnings(_result(std, condition=3e5), small, (0.05, 0.2), "mm")
    assert len(w) == 1 and "condition 3e+05" in w[0] and "Y y (9 mm)" in w[0]
    w = cells.cell_warnings(
        _result(std), (small[0] * 10, small[1]), (0.05, 0.2), "mm", "--help; --setup?"
    )
    assert len(w) == 1 and "rotation residual RMS" in w[0] and "--setup?" in w[0]
    w = cells.cell_warnings(_result(std, n=4), (small[0][:4], small[1][:4]), None, "mm")
    assert len(w) == 1 and "only 4 measurements" in w[0]


def test_plot_calibration_with_and_without_residuals(tmp_path):
    std = np.r_[
        1e-3,
        2e-3,
        3e-3,
        0.2,
        0.3,
        np.inf,
        1e-3,
        1e-3,
        1e-3,
        0.2,
        0.2,
        0.2,
        1e-3,
        1e-3,
        1e-3,
        0.1,
        0.1,
        0.1,
    ]
    r = _result(std, unknowns=3)
    p1 = plot_calibration(r, tmp_path / "sigma.png")  # no residuals: the 1-sigma bars only
    p2 = plot_calibration(r, tmp_path / "both.png", residuals=np.full((N, 6), 1e-3), title="t")
    p3 = r.plot(tmp_path / "method.png")  # CalibrationResult.plot is the same drawing
    for p in (p1, p2, p3):
        assert open(p, "rb").read(4) == b"\x89PNG"
    with pytest.raises(ValueError, match=r"\(N, 6\)"):
        plot_calibration(r, tmp_path / "x.png", residuals=np.zeros((N, 3)))
    batch = _result(std, unknowns=3, code=np.zeros(2, int))
    with pytest.raises(ValueError, match="batch of 2"):
        plot_calibration(batch, tmp_path / "x.png")
