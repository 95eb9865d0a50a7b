"""Pose/point files, data-set readers and stream alignment."""

import json

import jax
import numpy as np
import pytest
from shared_data import shared_data

import jaxcal as jc
from jaxcal.lie import se3, so3

DATA = shared_data("ethz-asl")


@pytest.fixture(scope="module")
def poses():
    return np.asarray(se3.random(jax.random.PRNGKey(0), (12,), translation_scale=500.0))


@pytest.mark.parametrize("suffix", [".csv", ".json"])
def test_save_load_round_trip(tmp_path, poses, suffix):
    t = np.linspace(0.0, 1.1, len(poses)) + 1.5e9
    path = tmp_path / f"poses{suffix}"
    jc.io.save_poses(path, poses, t=t, unit="mm")
    got = jc.io.load_poses(path, unit="mm")
    np.testing.assert_allclose(got.T, poses, atol=1e-12)
    np.testing.assert_array_equal(got.t, t)
    assert got.unit == "mm" and len(got) == len(poses)
    np.testing.assert_allclose(np.asarray(got), poses, atol=1e-12)


def test_headerless_and_matrix_columns(tmp_path, poses):
    q, t = (np.asarray(a) for a in se3.to_qt(poses))
    p7 = tmp_path / "p7.csv"
    np.savetxt(p7, np.hstack([t, q]), delimiter=",")
    np.testing.assert_allclose(jc.io.load_poses(p7).T, poses, atol=1e-12)
    p16 = tmp_path / "p16.csv"
    header = ",".join(f"m{i}{j}" for i in range(4) for j in range(4))
    np.savetxt(p16, poses.reshape(len(poses), 16), delimiter=",", header=header, comments="")
    np.testing.assert_allclose(jc.io.load_poses(p16).T, poses, atol=1e-15)
    p17 = tmp_path / "p17.csv"
    np.savetxt(
        p17, np.hstack([np.arange(len(poses))[:, None], poses.reshape(-1, 16)]), delimiter=","
    )
    got = jc.io.load_poses(p17)
    np.testing.assert_array_equal(got.t, np.arange(len(poses)))


def _write(tmp_path, text, name="bad.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "text, pattern",
    [
        (
            "x,y,z,qw,qx,qy,qz\n1,2,3,1,0,0,0\n1,2,abc,1,0,0,0\n",
            r"bad.csv: line 3, column z: not a number: 'abc'",
        ),
        (
            "x,y,z,qw,qx,qy,qz\n1,2,3,0.9,0,0,0\n",
            r"line 2, column qw..qz: quaternion is not unit \(norm 0.900000\)",
        ),
        ("x,y,z,qw,qx,qy,qz\n1,nan,3,1,0,0,0\n", r"line 2, column y: not finite"),
        ("x,y,z,qw,qx,qy,qz\n1,2,3,1,0,0\n", r"line 2: 6 values, header has 7"),
        ("a,b,c\n1,2,3\n", r"names neither"),
        ("1,2,3,4,5\n", r"5 columns without a header"),
        (
            ",".join(f"m{i}{j}" for i in range(4) for j in range(4))
            + "\n"
            + ",".join(["1"] * 16)
            + "\n",
            r"line 2, column m00..m22: rotation block is not orthonormal",
        ),
        ("", r"no poses"),
    ],
)
def test_bad_files_name_line_and_column(tmp_path, text, pattern):
    with pytest.raises(jc.io.PoseFileError, match=pattern):
        jc.io.load_poses(_write(tmp_path, text))


def test_json_errors_and_unit_check(tmp_path, poses):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"unit": "m", "poses": poses.tolist()}))
    with pytest.raises(ValueError, match="no silent conversion"):
        jc.io.load_poses(path, unit="mm")
    assert jc.io.load_poses(path).unit == "m"
    bad = _write(tmp_path, '{"unit": "mm", "poses": [[[1, 0], [0, 1]]]}', "b.json")
    with pytest.raises(ValueError, match=r"poses\[0\]: expected 4x4"):
        jc.io.load_poses(bad)
    broken = _write(tmp_path, '{"unit": "mm", "poses": [', "c.json")
    with pytest.raises(ValueError, match="line 1, column .*invalid JSON"):
        jc.io.load_poses(broken)


def test_load_points(tmp_path):
    pts = np.random.default_rng(0).normal(size=(20, 3))
    path = tmp_path / "pts.csv"
    np.savetxt(path, pts, delimiter=",", header="x,y,z", comments="")
    np.testing.assert_allclose(jc.io.load_points(path), pts, atol=1e-15)
    with pytest.raises(ValueError, match="line 3, column y: not a number"):
        jc.io.load_points(_write(tmp_path, "x,y,z\n1,2,3\n1,?,3\n"))


@pytest.mark.skipif(not DATA.is_dir(), reason="shared/data/ethz-asl not found beside the checkout")
def test_ethz_reader_on_shipped_data():
    a = jc.io.load_ethz(DATA / "robot_arm_complete_bag_color_and_ir_base_link_sr300_hinge.csv")
    b = jc.io.load_ethz(DATA / "robot_arm_complete_bag_color_and_ir_target_ir.csv")
    assert (len(a), len(b)) == (2817, 1703) and a.unit == "m"
    assert np.all(np.diff(a.t) > 0) and np.all(np.diff(b.t) > 0)
    assert bool(np.all(se3.is_pose(a.T, 1e-9)))
    # First line: 1487321563.68, 0.6177..., qx, qy, qz, qw = 0.5347..., -0.5142..., -0.4965...,
    # -0.4506...
    q = np.asarray(so3.from_matrix(a.T[0, :3, :3]))
    ref = np.array([-0.450630511528, 0.534764115264, -0.514214591398, -0.496530801764])
    np.testing.assert_allclose(np.abs(q @ ref), 1.0, atol=1e-9)
    np.testing.assert_allclose(a.T[0, :3, 3], [0.617706133479, 0.0325781567496, 0.89193495921])
    vicon = jc.io.load_ethz(DATA / "2017-04-09-18-13-10_vicon_prime_sense.csv")
    assert len(vicon) < 7093  # repeated stamps dropped
    assert np.all(np.diff(vicon.t) > 0)


def _coupled_streams(offset, seed=0):
    """Two rigidly coupled bodies with bursts of rotation; b's clock runs ``offset`` s ahead of
    a."""
    rng = np.random.default_rng(seed)
    X = np.asarray(se3.exp(np.array([0.3, -0.2, 0.9, 0.05, 0.1, -0.02])))

    def motion(t):
        # Angular velocity bursts make |omega| informative (docs/io.md, 'Unsynchronised streams').
        w = np.stack(
            [np.sin(1.3 * t) * np.exp(np.sin(0.7 * t)), np.cos(0.9 * t), np.sin(2.1 * t) ** 3], -1
        )
        R = np.asarray(so3.exp_matrix(0.8 * w))
        T = np.tile(np.eye(4), (len(t), 1, 1))
        T[:, :3, :3] = R
        T[:, :3, 3] = np.stack([np.sin(t), np.cos(0.5 * t), 0.1 * t], -1)
        return T

    ta = np.sort(rng.uniform(0.0, 30.0, 1500))  # ~50 Hz, jittered
    tb = np.arange(0.3, 29.7, 1 / 30.0)  # 30 Hz
    A = jc.io.PoseSeries(motion(ta), ta + 1000.0, "m")
    B = jc.io.PoseSeries(motion(tb - offset) @ X, tb + 1000.0, "m")
    return A, B, X


@pytest.mark.parametrize("offset", [0.0734, -0.21])
def test_time_offset_recovery_on_simulated_streams(offset):
    A, B, _ = _coupled_streams(offset)
    est = jc.io.estimate_time_offset(A, B, max_offset=0.5)
    assert abs(est - offset) < 0.005


def test_align_streams_pairs_the_right_instants():
    A, B, X = _coupled_streams(0.05, seed=1)
    al = jc.io.align_streams(A, B, offset=0.05)
    assert not al.estimated and len(al.t) > 0.9 * len(B)
    # b = a X at every paired instant, up to slerp error across the jittered 50 Hz stream's gaps.
    err = np.abs(al.T_a @ X - al.T_b).max()
    assert err < 2e-2
    wrong = jc.io.align_streams(A, B, offset=0.1)
    assert np.abs(wrong.T_a @ X - wrong.T_b).max() > 5 * err
    est = jc.io.align_streams(A, B, max_offset=0.5)
    assert est.estimated and abs(est.offset - 0.05) < 0.005


def test_interpolation_is_exact_on_constant_rate_rotation():
    t = np.linspace(0.0, 1.0, 11)
    axis = np.array([0.0, 0.6, 0.8])
    T = np.tile(np.eye(4), (11, 1, 1))
    T[:, :3, :3] = np.asarray(so3.exp_matrix(np.outer(1.5 * t, axis)))
    T[:, :3, 3] = np.outer(t, [1.0, 2.0, 3.0])
    s = jc.io.PoseSeries(T, t, "m")
    tq = np.array([0.05, 0.33, 0.97, 1.5])
    Ti, valid = jc.io.interpolate_poses(s, tq)
    np.testing.assert_array_equal(valid, [True, True, True, False])
    np.testing.assert_allclose(
        Ti[:3, :3, :3], np.asarray(so3.exp_matrix(np.outer(1.5 * tq[:3], axis))), atol=1e-12
    )
    np.testing.assert_allclose(Ti[:3, :3, 3], np.outer(tq[:3], [1.0, 2.0, 3.0]), atol=1e-12)


def test_select_spread_poses():
    T = np.asarray(se3.random(jax.random.PRNGKey(3), (200,)))
    idx = jc.io.select_spread_poses(T, 10)
    assert len(set(idx.tolist())) == 10
    q = np.asarray(so3.from_matrix(T[:, :3, :3]))

    def min_angle(sel):
        d = 2 * np.arccos(np.clip(np.abs(q[sel] @ q[sel].T), 0, 1))
        return d[~np.eye(len(sel), dtype=bool)].min()

    rand = np.random.default_rng(0).choice(200, 10, replace=False)
    assert min_angle(idx) > min_angle(rand)
    with pytest.raises(ValueError, match="k must be"):
        jc.io.select_spread_poses(T, 0)


def test_select_spread_poses_on_a_grid_of_positions_never_repeats_a_pose():
    # A common recording: a few orientations, each visited at several positions. Once every
    # orientation is taken the farthest position wins; no pose is chosen twice (it once returned
    # [0, 0, 0, 0, 0, 5, 10, 15]).
    R = np.asarray(se3.random(jax.random.PRNGKey(4), (4,)))[:, :3, :3]
    grid = np.array([[0, 0, 0], [100, 0, 0], [0, 100, 0], [0, 0, 100], [100, 100, 100]], float)
    T = np.tile(np.eye(4), (20, 1, 1))
    T[:, :3, :3] = np.repeat(R, 5, axis=0)
    T[:, :3, 3] = np.tile(grid, (4, 1))
    idx = jc.io.select_spread_poses(T, 8)
    assert len(set(idx.tolist())) == 8
    assert set((idx // 5).tolist()) == {0, 1, 2, 3}  # every orientation
    assert len(set(jc.io.select_spread_poses(T, 20).tolist())) == 20


def test_csv_sidecar_unit(tmp_path, poses):
    path = tmp_path / "robot.csv"
    jc.io.save_poses(path, poses)
    (tmp_path / "robot.csv.meta.json").write_text('{"unit": "mm"}')
    assert jc.io.load_poses(path).unit == "mm"
    with pytest.raises(ValueError, match="sidecar unit is 'mm'"):
        jc.io.load_poses(path, unit="m")


def test_rounded_and_float32_matrices_are_snapped_onto_se3(tmp_path, poses):
    """Robot controllers print 6 decimals and ROS/CSV exports store float32: |R^T R - I| ~ 1e-6.
    Those files load (snapped to the nearest rotation, the change reported); a rotation block off
    by 2e-3 is still refused with the file and line."""
    header = ",".join(f"m{i}{j}" for i in range(4) for j in range(4))
    rows = [",".join(f"{v:.6f}" for v in T.ravel()) for T in poses]
    p6 = _write(tmp_path, header + "\n" + "\n".join(rows) + "\n", "six.csv")
    p32 = tmp_path / "f32.json"
    p32.write_text(
        json.dumps({"unit": "mm", "poses": poses.astype(np.float32).astype(float).tolist()})
    )
    for path, err in ((p6, 5e-7), (p32, 1e-7)):
        s = jc.io.load_poses(path)
        R = s.T[:, :3, :3]
        np.testing.assert_allclose(
            np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-14
        )
        assert np.all(np.linalg.det(R) > 0) and np.all(s.T[:, 3] == [0, 0, 0, 1])
        assert 1e-9 < s.input_correction < 1e-5
        np.testing.assert_allclose(s.T[:, :3, :3], poses[:, :3, :3], atol=10 * err)
        np.testing.assert_allclose(s.T[:, :3, 3], poses[:, :3, 3], atol=1e-3)
    bent = poses.copy()
    bent[4, 0, 0] += 2e-3
    rows[4] = ",".join(f"{v:.6f}" for v in bent[4].ravel())
    with pytest.raises(
        jc.io.PoseFileError, match=r"bent.csv: line 6, column m00..m22: rotation block"
    ):
        jc.io.load_poses(_write(tmp_path, header + "\n" + "\n".join(rows) + "\n", "bent.csv"))


def test_utf8_bom_and_non_utf8_files(tmp_path, poses):
    """Excel's "CSV UTF-8" starts with a byte-order mark: every reader drops it (a headerless file
    keeps its first row); a file in another encoding names the file and line."""
    bom = "\ufeff"
    src = tmp_path / "p.csv"
    jc.io.save_poses(src, poses)
    path = _write(tmp_path, bom + src.read_text(), "bom.csv")
    np.testing.assert_allclose(jc.io.load_poses(path).T, poses, atol=1e-12)
    doc = json.dumps({"unit": "mm", "poses": poses.tolist()})
    assert len(jc.io.load_poses(_write(tmp_path, bom + doc, "bom.json"))) == len(poses)
    pts = _write(tmp_path, bom + "1,2,3\n4,5,6\n", "pts.csv")
    np.testing.assert_array_equal(jc.io.load_points(pts), [[1, 2, 3], [4, 5, 6]])
    from jaxcal.cli._calibrate_kinematics import load_joints

    np.testing.assert_array_equal(load_joints(pts), [[1, 2, 3], [4, 5, 6]])
    latin1 = tmp_path / "latin1.csv"
    latin1.write_bytes("x,y,z\n1,2,3\n°C,1,2\n".encode("latin-1"))
    with pytest.raises(jc.io.PoseFileError, match=r"latin1.csv: line 3: not UTF-8 text"):
        jc.io.load_points(latin1)


def test_a_directory_is_not_a_file(tmp_path):
    (tmp_path / "adir.csv").mkdir()
    for load in (jc.io.load_poses, jc.io.load_points, jc.io.load_ethz):
        with pytest.raises(jc.io.PoseFileError, match=r"adir.csv: is a directory"):
            load(tmp_path / "adir.csv")


def test_whitespace_lines_and_trailing_commas(tmp_path, poses):
    src = tmp_path / "p.csv"
    jc.io.save_poses(src, poses)
    lines = src.read_text().splitlines()
    ws = _write(tmp_path, "\n".join(lines[:5] + ["   ", "\t"] + lines[5:]) + "\n  \n", "ws.csv")
    np.testing.assert_allclose(jc.io.load_poses(ws).T, poses, atol=1e-12)
    for name, body in (("comma.csv", lines), ("comma_nohdr.csv", lines[1:])):
        path = _write(tmp_path, "".join(f"{line},\n" for line in body), name)
        np.testing.assert_allclose(jc.io.load_poses(path).T, poses, atol=1e-12)
    short = _write(tmp_path, lines[0] + ",\n" + ",".join(lines[1].split(",")[:6]) + ",,\n")
    with pytest.raises(jc.io.PoseFileError, match=r"line 2, column qz: not a number: ''"):
        jc.io.load_poses(short)


def test_json_unit_stamps_and_messages(tmp_path, poses):
    def load(doc, name="j.json"):
        return jc.io.load_poses(_write(tmp_path, json.dumps(doc), name))

    assert load({"unit": None, "poses": poses.tolist()}).unit == ""
    with pytest.raises(jc.io.PoseFileError, match=r'"unit" must be a string'):
        load({"unit": 5, "poses": poses.tolist()})
    t = np.arange(len(poses), dtype=float)
    t[5] = np.nan
    with pytest.raises(jc.io.PoseFileError, match=r"j.json: t\[5\]: not finite: nan"):
        load({"unit": "mm", "poses": poses.tolist(), "t": t.tolist()})
    with pytest.raises(jc.io.PoseFileError, match=r"'t' must be a flat list .* shape \(12, 1\)"):
        load({"unit": "mm", "poses": poses.tolist(), "t": t[:, None].tolist()})
    with pytest.raises(
        jc.io.PoseFileError, match=r"j.json: poses\[0\]: rotation block is not orthonormal"
    ):
        load({"unit": "mm", "poses": [[[1.0] * 4] * 4]})


def test_point_file_sidecar_unit(tmp_path):
    path = _write(tmp_path, "x,y,z\n1,2,3\n", "pts.csv")
    (tmp_path / "pts.csv.meta.json").write_text('{"unit": "mm"}')
    assert jc.io.load_points(path, unit="mm").shape == (1, 3)
    with pytest.raises(jc.io.PoseFileError, match="sidecar unit is 'mm', caller asked for 'm'"):
        jc.io.load_points(path, unit="m")


def test_stamps_checked_with_the_file_named(poses):
    t = np.arange(len(poses), dtype=float)
    for bad, pattern in ((np.nan, r"finite, t\[4\] = nan"), (3.0, r"t\[4\] = 3.0 follows t\[3\]")):
        tb = t.copy()
        tb[4] = bad
        s = jc.io.PoseSeries(poses, tb, "mm", "robot.csv")
        with pytest.raises(ValueError, match=r"robot.csv: time stamps must be .*" + pattern):
            jc.io.interpolate_poses(s, [0.5])
