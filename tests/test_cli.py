"""The `jaxcal` command end to end (subprocess), on generated files with known ground truth."""

import atexit
import json
import os
import shutil
import subprocess
import sys
import tempfile

import jax
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.lie import se3

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# The CLI subprocesses share one compilation cache of their own (the test workers run without one,
# see the Makefile): each later run loads what the first compiled, as a user's second run does.
_CACHE = tempfile.mkdtemp(prefix="jaxcal-test-cli-cache-")
atexit.register(shutil.rmtree, _CACHE, True)
_ENV = {k: v for k, v in os.environ.items() if k != "JAXCAL_NO_CACHE"} | {"XDG_CACHE_HOME": _CACHE}


def run(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "jaxcal", *args],
        cwd=ROOT,
        env=_ENV,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def hand_eye(robot, sensor, *args):
    """``jaxcal calibrate hand-eye --robot ROBOT --sensor SENSOR ARGS``."""
    return run("calibrate", "hand-eye", "--robot", str(robot), "--sensor", str(sensor), *args)


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    d = tmp_path_factory.mktemp("cell")
    prob = jc.sim.hand_eye_problem(
        jax.random.PRNGKey(3), n_poses=12, rotation_noise=1e-4, translation_noise=0.05, scale=1000.0
    )
    jc.io.save_poses(d / "robot.csv", np.asarray(prob.T_base_gripper), unit="mm")
    jc.io.save_poses(d / "sensor.csv", np.asarray(prob.T_cam_target), unit="mm")
    return d, prob


def test_calibrate_hand_eye_round_trip_with_json(cell):
    d, prob = cell
    out = d / "result.json"
    proc = hand_eye(
        d / "robot.csv", d / "sensor.csv", "--unit", "mm", "--json", out, "--plot", d / "res.png"
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "1-sigma translation (mm" in proc.stdout and "status: ok" in proc.stdout
    doc = json.loads(out.read_text())
    assert doc["status"] == "ok" and doc["unit"] == "mm" and doc["method"] == "lm"
    ang, dist = se3.distance(np.asarray(doc["X"]), prob.X)
    assert float(ang) < 1e-3 and float(dist) < 0.2  # noise 0.006 deg / 0.05 mm
    assert len(doc["std"]) == 6 and np.array(doc["covariance"]).shape == (6, 6)
    assert 0 < doc["std"][3] < 1.0
    assert doc["warnings"] == [] and "rows" not in doc  # outliers: row i of both files
    assert (d / "res.png").read_bytes()[:4] == b"\x89PNG"


def test_bad_file_reports_line_and_column_and_fails(cell, tmp_path):
    d, _ = cell
    lines = (d / "sensor.csv").read_text().splitlines()
    cells = lines[3].split(",")
    cells[2] = "oops"
    lines[3] = ",".join(cells)
    bad = tmp_path / "sensor_bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    proc = hand_eye(d / "robot.csv", bad)
    assert proc.returncode == 1
    assert "sensor_bad.csv: line 4, column z: not a number: 'oops'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1  # one-line reason, no traceback


def test_mismatched_files_and_missing_file_fail_clearly(cell, tmp_path):
    d, prob = cell
    short = tmp_path / "short.csv"
    jc.io.save_poses(short, np.asarray(prob.T_cam_target)[:5])
    proc = hand_eye(d / "robot.csv", short)
    assert proc.returncode == 1 and "rows must pair up" in proc.stderr
    proc = hand_eye(tmp_path / "nope.csv", short)
    assert proc.returncode == 1 and "no such file" in proc.stderr


def test_hand_eye_warns_when_the_frames_do_not_fit(cell):
    """A wrong --sensor-inverse (or --setup) leaves a rotation residual no camera has: warned as
    robot-world does, naming the likely causes."""
    d, _ = cell
    proc = hand_eye(d / "robot.csv", d / "sensor.csv", "--sensor-inverse")
    assert "warning: rotation residual RMS" in proc.stdout, proc.stdout + proc.stderr[-2000:]
    assert "--setup? --sensor-inverse?" in proc.stdout


def test_max_poses_outliers_name_the_files_rows(cell, tmp_path):
    """With --max-poses the outliers are the files' rows (0-based, as without it), not positions
    among the poses used; the JSON lists the rows used."""
    d, prob = cell
    G, C = np.asarray(prob.T_base_gripper), np.asarray(prob.T_cam_target).copy()
    used = np.sort(jc.io.select_spread_poses(G, 10))
    k = 7
    row = int(used[k])
    assert row != k  # the selection skips earlier rows
    C[row, :3, :3] = np.asarray(jc.lie.so3.exp_matrix(np.array([0.0, 0.1, 0.0]))) @ C[row, :3, :3]
    jc.io.save_poses(tmp_path / "sensor.csv", C)
    out = tmp_path / "r.json"
    proc = hand_eye(
        d / "robot.csv", tmp_path / "sensor.csv", "--unit", "mm", "--max-poses", "10", "--json", out
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"1 of 10 poses used down-weighted (file rows #{row}, 0-based)" in proc.stdout
    doc = json.loads(out.read_text())
    assert doc["outliers"] == [row] and doc["rows"] == used.tolist()


def _main(capsys, *args):
    """``jaxcal ARGS`` in this process (input errors stop before any solve): exit code, stderr."""
    from jaxcal.cli._main import main

    code = main(list(args))
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err  # one line, no traceback
    return code, err


def test_input_errors_are_one_line(capsys, tmp_path):
    """Units that disagree (pose JSON, point sidecars), a directory for a file, bad option values
    and stamps that repeat: exit 1 with one line naming the file or option."""
    T = np.asarray(se3.random(jax.random.PRNGKey(0), (12,), translation_scale=0.5))
    for name, unit in (("mm.json", "mm"), ("m.json", "m")):
        (tmp_path / name).write_text(json.dumps({"unit": unit, "poses": T.tolist()}))
    for name, unit in (("x.csv", "mm"), ("y.csv", "m")):
        np.savetxt(tmp_path / name, np.eye(3), delimiter=",")
        (tmp_path / f"{name}.meta.json").write_text(json.dumps({"unit": unit}))
    jc.io.save_poses(tmp_path / "r.csv", T, t=np.r_[0.0, 1.0, 1.0, np.arange(3.0, 12.0)])
    jc.io.save_poses(tmp_path / "c.csv", T, t=np.arange(12.0))
    p = str(tmp_path)
    cases = [
        (
            ["hand-eye", "--robot", f"{p}/mm.json", "--sensor", f"{p}/m.json"],
            "pose files disagree on the length unit (",
        ),
        (["pivot", "--poses", f"{p}/m.json", "--unit", "mm"], "file unit is 'm', caller"),
        (["plane", "--points", f"{p}/x.csv", "--unit", "m"], "sidecar unit is 'mm', caller"),
        (
            ["groove", "--points-x", f"{p}/x.csv", "--points-y", f"{p}/y.csv"],
            "point files disagree on the length unit",
        ),
        (["plane", "--points", p], "is a directory"),
        (
            ["hand-eye", "--robot", f"{p}/r.csv", "--sensor", f"{p}/c.csv", "--noise", "0", "0"],
            "--noise ROT_DEG TRANS: both 1-sigma must be positive (deg, length unit), got 0 0",
        ),
        (
            ["hand-eye", "--robot", f"{p}/r.csv", "--sensor", f"{p}/c.csv", "--align"],
            "r.csv: time stamps must be strictly increasing, but t[2] = 1.0 follows t[1] = 1.0",
        ),
    ]
    for args, message in cases:
        code, err = _main(capsys, "calibrate", *args)
        assert code == 1 and err.startswith("jaxcal calibrate: error: ") and message in err, err
    code, err = _main(capsys, "sweep", "--levels", "0")
    assert code == 1 and "--levels must be at least 1, got 0" in err


def test_library_warnings_print_as_one_line(capsys, monkeypatch):
    # (A truncated bag's BagTruncatedWarning printed with Python's file:line and source line.)
    from jaxcal.cli import _sweep

    def warns(args):
        import warnings

        warnings.warn("the bag ends mid-message: 3 samples kept", jc.io.BagTruncatedWarning, 2)
        return 0

    monkeypatch.setattr(_sweep, "run_sweep", warns)
    code, err = _main(capsys, "sweep")
    assert code == 0 and err == "warning: the bag ends mid-message: 3 samples kept\n", err


def test_pivot_takes_the_files_unit_and_json_to_a_directory_fails(tmp_path):
    T = np.asarray(
        jc.sim.pivot_poses(jax.random.PRNGKey(1), [0.0, 0.0, 0.15], [0.1, 0.05, 0.9], n=20)
    )
    (tmp_path / "pivot.json").write_text(json.dumps({"unit": "m", "poses": T.tolist()}))
    proc = run(
        "calibrate", "pivot", "--poses", str(tmp_path / "pivot.json"), "--json", str(tmp_path)
    )
    assert "tip (tool frame) m:" in proc.stdout, proc.stdout + proc.stderr[-2000:]
    assert proc.returncode == 1 and "Is a directory" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1  # no traceback


def test_help_texts_explain_frames():
    proc = run("calibrate", "hand-eye", "--help")
    assert proc.returncode == 0 and "T_base_gripper" in proc.stdout and "eye-to-hand" in proc.stdout
    proc = run("--help")
    assert proc.returncode == 0 and "T_a_b maps frame-b coordinates" in proc.stdout


@pytest.mark.parametrize(
    "problem, frames",
    [
        ("plane", ["unit normal (towards F's origin), in F", "all in one frame F"]),
        ("cylinder", ["unit axis and radius, in F", "all in one frame F"]),
        ("sphere", ["Centre and radius, in F", "all in one frame F"]),
        ("pivot", ["T_cam_marker", "tip is in the marker frame, pivot in the\ncamera frame"]),
        ("groove", ["T = T_F_tool", "x axis along the X groove", "all in one frame F"]),
    ],
)
def test_geometry_help_texts_explain_frames(problem, frames, capsys):
    # README: "jaxcal calibrate --help  # plane, sphere, pivot, groove, ...; every command explains
    # its frames". These five printed only their options (no description): what frame the answer
    # is in was nowhere in their help.
    from jaxcal.cli._main import main

    with pytest.raises(SystemExit) as exit_:
        main(["calibrate", problem, "--help"])
    out = capsys.readouterr().out
    assert exit_.value.code == 0
    for text in frames:
        assert text in out, out


def test_calibrate_plane_and_cylinder_from_point_files(tmp_path):
    rng = np.random.default_rng(0)
    n = np.array([0.2, -0.3, 0.93])
    n /= np.linalg.norm(n)
    e1 = np.cross(n, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    uv = rng.uniform(-20, 20, (40, 2))
    plane_pts = (
        np.array([5.0, 1.0, 60.0])
        + uv[:, :1] * e1
        + uv[:, 1:] * e2
        + 0.01 * rng.normal(size=(40, 1)) * n
    )
    np.savetxt(tmp_path / "plane.csv", plane_pts, delimiter=",", header="x,y,z", comments="")
    out = tmp_path / "plane.json"
    proc = run(
        "calibrate",
        "plane",
        "--points",
        str(tmp_path / "plane.csv"),
        "--unit",
        "mm",
        "--json",
        str(out),
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(out.read_text())
    assert (
        abs(abs(np.dot(doc["normal"], n)) - 1.0) < 1e-5
        and doc["unit"] == "mm"
        and len(doc["std"]) == 3
    )
    # Cylinder: radius 12 mm about the z axis through (3, -4, 0), half of the circumference.
    ang = rng.uniform(0, np.pi, 200)
    z = rng.uniform(-30, 30, 200)
    cyl = np.stack([3 + 12 * np.cos(ang), -4 + 12 * np.sin(ang), z], -1) + 0.005 * rng.normal(
        size=(200, 3)
    )
    np.savetxt(tmp_path / "cyl.csv", cyl, delimiter=",")
    out = tmp_path / "cyl.json"
    proc = run("calibrate", "cylinder", "--points", str(tmp_path / "cyl.csv"), "--json", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(out.read_text())
    assert abs(doc["radius"] - 12.0) < 0.01 and abs(abs(doc["axis"][2]) - 1.0) < 1e-4


def _floats(line: str) -> np.ndarray:
    return np.array([float(v) for v in line.rsplit(":", 1)[1].split()])


@pytest.mark.slow
def test_demo_prints_calibrations_with_uncertainty(tmp_path):
    # the command `make demo` runs (~50 s): simulated cell against its truth, then the ETH set
    from jaxcal.cli._demo import _ethz_dir

    if _ethz_dir() is None:
        pytest.skip("ETH data set (../shared/data/ethz-asl) not here")
    plot = tmp_path / "demo.png"
    proc = run("demo", "--plot", str(plot), timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout
    lm = next(line.split() for line in out.splitlines() if line.startswith("lm "))
    rot_err, trans_err, s_rot, s_t = (float(v) for v in lm[1:5])
    assert 0 < s_rot < 0.1 and 0 < s_t < 1.0, lm  # 1-sigma (deg, mm) at 0.1 deg / 0.5 mm noise
    assert rot_err < 4 * s_rot and trans_err < 4 * s_t, lm  # errors from the simulated truth
    assert out.count("method: lm   status: ok") == 2  # simulated and real (robust) solves
    sim_std, real_std = (
        _floats(line) for line in out.splitlines() if line.strip().startswith("1-sigma translation")
    )
    assert np.all((sim_std > 0) & (sim_std < 1.0)), sim_std  # mm
    assert "ETH ASL robot arm" in out and "well-spread stations used" in out
    assert np.all((real_std > 0) & (real_std < 0.01)), real_std  # m
    assert plot.read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "demo_ethz.png").read_bytes()[:4] == b"\x89PNG"


def test_hand_eye_warns_when_the_files_seem_to_mix_m_and_mm(cell, tmp_path):
    """Files without a stated unit, one in m and the other in mm: the rotation residual looks
    normal, so nothing warned before; the translations' median lengths (1000x apart) do."""
    from jaxcal.cli._calibrate_cells import unit_warnings

    d, prob = cell
    G, C = np.asarray(prob.T_base_gripper), np.asarray(prob.T_cam_target)
    assert unit_warnings(G, C, "mm") == []  # the cell as simulated: both in mm
    in_m = G.copy()
    in_m[:, :3, 3] /= 1000.0
    (w,) = unit_warnings(in_m, C)
    assert w.startswith("the sensor translations are") and "same length unit" in w
    assert unit_warnings(G, C * np.array([1.0, 1, 1, 0])[:, None]) == []  # no translation at all
    jc.io.save_poses(tmp_path / "robot_m.csv", in_m)
    jc.io.save_poses(tmp_path / "sensor_mm.csv", C)
    proc = hand_eye(tmp_path / "robot_m.csv", tmp_path / "sensor_mm.csv")
    assert "warning: the sensor translations are" in proc.stdout, proc.stdout + proc.stderr[-2000:]
