"""ROS 1 / ROS 2 bags: written here with rosbags' own writers from jaxcal.sim cells with ground
truth, read back with jaxcal.io.read_bag (TF chains, pose topics, CameraInfo), damaged, and fed to
the CLI."""

import json
import sys

import jax
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.lie import so3

rosbags = pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import (  # noqa: E402
    CompressionFormat,
    CompressionMode,
    StoragePlugin,
    Writer as Writer2,
)
from rosbags.typesys import (  # noqa: E402
    Stores,
    get_types_from_msg,
    get_typestore,
)

STORES = {1: get_typestore(Stores.ROS1_NOETIC), 2: get_typestore(Stores.ROS2_HUMBLE)}
# Noetic's store has no tf2_msgs; its definition is one line (tf2_msgs/msg/TFMessage.msg).
STORES[1].register(
    get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
)
T0 = 1_700_000_000  # an epoch-sized start, as real bags have (s)
_quat = jax.jit(so3.from_matrix)
K_TRUE = np.array([[610.5, 0.0, 321.25], [0.0, 611.0, 239.5], [0.0, 0.0, 1.0]])
D_TRUE = np.array([0.11, -0.23, 0.001, -0.002, 0.05])


def _pose_z(angle, p):
    """A pose rotated by ``angle`` (rad) about z, at ``p``."""
    T = np.eye(4)
    c, s = np.cos(angle), np.sin(angle)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = p
    return T


class _Bag:
    """A bag being written: ``add(topic, t_ns, msg)``, ``tf(t_ns, [(parent, child, T)])``."""

    def __init__(self, path, ros: int, storage="mcap", chunk=None, zstd=False):
        self.ros, self.ts = ros, STORES[ros]
        self.types = self.ts.types
        if ros == 1:
            self.w = Writer1(path)
            if chunk:
                self.w.chunk_threshold = chunk
        else:
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer2(path, version=9, storage_plugin=plugin)
            if zstd:  # compressed MCAP chunks (ros2 bag record --compression-mode storage)
                self.w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self.w.open()
        self.conns = {}

    def _conn(self, topic, msgtype):
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.ts)
        return self.conns[topic]

    def header(self, t_ns, frame):
        stamp = self.types["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        H = self.types["std_msgs/msg/Header"]
        extra = {"seq": 0} if self.ros == 1 else {}
        return H(stamp=stamp, frame_id=frame, **extra)

    def add(self, topic, t_ns, msg):
        conn = self._conn(topic, msg.__msgtype__)
        ser = self.ts.serialize_ros1 if self.ros == 1 else self.ts.serialize_cdr
        self.w.write(conn, t_ns, ser(msg, msg.__msgtype__))

    def _qp(self, T):
        q = np.asarray(_quat(np.asarray(T)[None, :3, :3]))[0]
        Q = self.types["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0])
        return Q, T[:3, 3]

    def transform_stamped(self, t_ns, parent, child, T):
        g = self.types
        Q, p = self._qp(T)
        tr = g["geometry_msgs/msg/Transform"](
            translation=g["geometry_msgs/msg/Vector3"](*p), rotation=Q
        )
        return g["geometry_msgs/msg/TransformStamped"](
            header=self.header(t_ns, parent), child_frame_id=child, transform=tr
        )

    def tf(self, t_ns, links, static=False):
        msg = self.types["tf2_msgs/msg/TFMessage"](
            transforms=[self.transform_stamped(t_ns, p, c, T) for p, c, T in links]
        )
        self.add("/tf_static" if static else "/tf", t_ns, msg)

    def pose(self, topic, t_ns, frame, T):
        g = self.types
        Q, p = self._qp(T)
        pose = g["geometry_msgs/msg/Pose"](position=g["geometry_msgs/msg/Point"](*p), orientation=Q)
        msg = g["geometry_msgs/msg/PoseStamped"](header=self.header(t_ns, frame), pose=pose)
        self.add(topic, t_ns, msg)

    def odometry(self, topic, t_ns, frame, child, T):
        g = self.types
        Q, p = self._qp(T)
        pose = g["geometry_msgs/msg/Pose"](position=g["geometry_msgs/msg/Point"](*p), orientation=Q)
        pwc = g["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))
        twist = g["geometry_msgs/msg/TwistWithCovariance"](
            twist=g["geometry_msgs/msg/Twist"](
                linear=g["geometry_msgs/msg/Vector3"](0, 0, 0),
                angular=g["geometry_msgs/msg/Vector3"](0, 0, 0),
            ),
            covariance=np.zeros(36),
        )
        msg = g["nav_msgs/msg/Odometry"](
            header=self.header(t_ns, frame), child_frame_id=child, pose=pwc, twist=twist
        )
        self.add(topic, t_ns, msg)

    def camera_info(self, topic, t_ns, frame):
        g = self.types
        P = np.hstack([K_TRUE, np.zeros((3, 1))]).ravel()
        names = ("D", "K", "R", "P") if self.ros == 1 else ("d", "k", "r", "p")
        roi = g["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        kw = dict(zip(names, (D_TRUE, K_TRUE.ravel(), np.eye(3).ravel(), P), strict=False))
        msg = g["sensor_msgs/msg/CameraInfo"](
            header=self.header(t_ns, frame),
            height=480,
            width=640,
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=roi,
            **kw,
        )
        self.add(topic, t_ns, msg)

    def close(self):
        self.w.close()


# ---------------------------------------------------------------------------------------------
# Cell 1: 12 hand-eye stations (jaxcal.sim, noise-free), robot chain base_link -> link1 -> tool0
# (both moving) under a static world -> base_link, the camera's detections as TF camera -> target
# and as a PoseStamped topic, and a CameraInfo topic.

N_STATIONS = 12
DT_NS = 50_000_000  # 20 Hz


@pytest.fixture(scope="module")
def cell():
    p = jc.sim.hand_eye_problem(jax.random.PRNGKey(7), n_poses=N_STATIONS)
    G, C = np.asarray(p.T_base_gripper), np.asarray(p.T_cam_target)
    A = G @ C  # T_base_link1: any moving pose (link1 -> tool0 is then inv(C))
    S = _pose_z(0.3, [1.0, 2.0, 0.0])  # T_world_base
    t_ns = T0 * 10**9 + DT_NS * np.arange(N_STATIONS)
    return dict(G=G, C=C, A=A, S=S, t_ns=t_ns, X=np.asarray(p.X), Y=np.asarray(p.Y))


def _write_cell(path, cell, ros, storage="mcap"):
    b = _Bag(path, ros, storage)
    b.tf(int(cell["t_ns"][0]) - 10**9, [("world", "base_link", cell["S"])], static=True)
    b.camera_info("/camera/camera_info", int(cell["t_ns"][0]), "camera")
    for i, t in enumerate(cell["t_ns"]):
        t = int(t)
        A = cell["A"][i]
        b.tf(t, [("base_link", "link1", A), ("link1", "tool0", np.linalg.inv(A) @ cell["G"][i])])
        b.tf(t, [("camera", "target", cell["C"][i])])  # the detection: another message
        b.pose("/aruco/pose", t, "camera", cell["C"][i])
        b.odometry("/odom", t, "odom", "tool0", cell["G"][i])
    b.close()
    return path


@pytest.fixture(scope="module")
def bags(cell, tmp_path_factory):
    d = tmp_path_factory.mktemp("bags")
    return {
        "ros1": _write_cell(d / "cell.bag", cell, 1),
        "mcap": _write_cell(d / "cell_mcap", cell, 2, "mcap"),
        "db3": _write_cell(d / "cell_db3", cell, 2, "sqlite3"),
    }


@pytest.mark.parametrize("kind", ["ros1", "mcap", "db3"])
def test_tf_chain_and_topics_read_back_exactly(bags, cell, kind):
    G, C, S = cell["G"], cell["C"], cell["S"]
    t_true = cell["t_ns"] * 1e-9
    robot = jc.io.read_bag(bags[kind], ("base_link", "tool0"))
    assert robot.unit == "m" and robot.T.shape == (N_STATIONS, 4, 4)
    np.testing.assert_allclose(robot.t, t_true, rtol=0, atol=1e-6)
    np.testing.assert_allclose(robot.T, G, atol=1e-12)
    # Through the static world -> base_link, given as "parent:child".
    np.testing.assert_allclose(jc.io.read_bag(bags[kind], "world:tool0").T, S @ G, atol=1e-12)
    # Up the tree from the parent side: T_tool0_world.
    inv = jc.io.read_bag(bags[kind], ("tool0", "world"))
    np.testing.assert_allclose(inv.T, np.linalg.inv(S @ G), atol=1e-12)
    sensor = jc.io.read_bag(bags[kind], ("camera", "target"))
    np.testing.assert_allclose(sensor.T, C, atol=1e-12)
    np.testing.assert_array_equal(sensor.t, robot.t)
    topic = jc.io.read_bag(bags[kind], topic="/aruco/pose")
    np.testing.assert_allclose(topic.T, C, atol=1e-12)
    np.testing.assert_allclose(jc.io.read_bag(bags[kind], topic="/odom").T, G, atol=1e-12)
    cam = jc.io.read_bag(bags[kind], camera_info="/camera/camera_info")
    np.testing.assert_array_equal(cam.K, K_TRUE)
    np.testing.assert_array_equal(cam.distortion, D_TRUE)
    got = (cam.width, cam.height, cam.distortion_model, cam.frame_id)
    assert got == (640, 480, "plumb_bob", "camera")


@pytest.fixture(scope="module")
def from_arrays(cell):
    # The CLI's own call (same options, so one compilation serves both).
    return jc.hand_eye(
        cell["G"],
        cell["C"],
        setup="eye_in_hand",
        method="lm",
        robust=None,
        ransac=False,
        noise=None,
        unit="m",
    )


def test_noise_free_calibration_from_bag_equals_arrays(bags, cell, from_arrays):
    robot = jc.io.read_bag(bags["ros1"], ("world", "tool0"))
    sensor = jc.io.read_bag(bags["ros1"], topic="/aruco/pose")
    base = jc.io.read_bag(bags["ros1"], ("world", "base_link"))  # static: one pose
    assert len(base) == 1
    G = np.linalg.inv(base.T[0]) @ robot.T
    r = jc.hand_eye(
        G,
        sensor.T,
        setup="eye_in_hand",
        method="lm",
        robust=None,
        ransac=False,
        noise=None,
        unit="m",
    )
    assert str(r.status) == "ok"
    np.testing.assert_allclose(r.X, from_arrays.X, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.X, cell["X"], rtol=0, atol=1e-8)


@pytest.mark.parametrize(
    "kind,sensor",
    [("mcap", ["--sensor-frames", "camera:target"]), ("ros1", ["--sensor-topic", "/aruco/pose"])],
)
def test_cli_hand_eye_from_bag(bags, cell, from_arrays, tmp_path, kind, sensor, capsys):
    out = tmp_path / "r.json"
    rc = jc.cli.main(
        [
            "calibrate",
            "hand-eye",
            "--bag",
            str(bags[kind]),
            "--robot-frames",
            "base_link:tool0",
            *sensor,
            "--json",
            str(out),
        ]
    )
    assert rc == 0, capsys.readouterr().err
    doc = json.loads(out.read_text())
    assert doc["unit"] == "m" and doc["num_stations"] == N_STATIONS
    np.testing.assert_allclose(np.array(doc["X"]), from_arrays.X, rtol=0, atol=1e-9)
    assert f"{N_STATIONS} stations" in capsys.readouterr().out


def test_cli_bag_info(bags, capsys):
    assert jc.cli.main(["bag", "info", str(bags["ros1"])]) == 0
    out = capsys.readouterr().out
    assert "ROS 1 bag" in out
    rows = {line.split()[0]: line.split() for line in out.splitlines()[1:] if line.strip()}
    assert rows["/aruco/pose"][1:3] == ["geometry_msgs/PoseStamped", str(N_STATIONS)]
    assert abs(float(rows["/aruco/pose"][3]) - 20.0) < 1e-6  # 20 Hz
    assert abs(float(rows["/aruco/pose"][4]) - (N_STATIONS - 1) * 0.05) < 1e-6
    assert rows["world->base_link"][1] == "static" and rows["base_link->link1"][1] == "dynamic"
    assert rows["link1->tool0"][2] == str(N_STATIONS)
    info = jc.io.bag_info(bags["mcap"])
    assert info.truncated is None and info.format == "ROS 2 mcap"
    assert {(p, c, s) for p, c, s, *_ in info.tf} == {
        ("world", "base_link", True),
        ("base_link", "link1", False),
        ("link1", "tool0", False),
        ("camera", "target", False),
    }


def test_missing_frame_or_topic_names_what_exists(bags, capsys):
    with pytest.raises(
        ValueError,
        match=r"no TF frame 'tool9'.*base_link, camera, link1, target, "
        r"tool0, world",
    ):
        jc.io.read_bag(bags["mcap"], ("base_link", "tool9"))
    with pytest.raises(
        ValueError, match=r"no topic '/nope'.*/aruco/pose \(geometry_msgs/msg/PoseStamped\)"
    ):
        jc.io.read_bag(bags["ros1"], topic="/nope")
    with pytest.raises(
        ValueError, match=r"/camera/camera_info is sensor_msgs/msg/CameraInfo, not a pose"
    ):
        jc.io.read_bag(bags["ros1"], topic="/camera/camera_info")
    with pytest.raises(
        ValueError, match=r"'camera' \(tree root 'camera'\) and 'tool0' \(tree root 'world'\)"
    ):
        jc.io.read_bag(bags["ros1"], ("camera", "tool0"))
    with pytest.raises(ValueError, match="exactly one of"):
        jc.io.read_bag(bags["ros1"], ("a", "b"), topic="/aruco/pose")
    with pytest.raises(ValueError, match="frames: expected 'parent:child'"):
        jc.io.read_bag(bags["ros1"], "base_link")
    with pytest.raises(FileNotFoundError, match="no such bag"):
        jc.io.read_bag(bags["ros1"].parent / "none.bag", ("a", "b"))
    rc = jc.cli.main(
        [
            "calibrate",
            "hand-eye",
            "--bag",
            str(bags["ros1"]),
            "--robot-frames",
            "base_link:tool0",
            "--sensor-frames",
            "camera:marker",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 1 and "no TF frame 'marker' in the bag; its frames: base_link" in err


def test_missing_rosbags_names_the_extra(bags, monkeypatch):
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)  # import fails as if not installed
    with pytest.raises(ImportError, match=r"pip install jaxcal\[ros\]"):
        jc.io.read_bag(bags["ros1"], ("base_link", "tool0"))


def _rodrigues(w):
    """``(n, 3, 3)`` rotations exp([w]x), written out (an independent truth for slerp)."""
    w = np.atleast_2d(w)
    th = np.linalg.norm(w, axis=1)[:, None, None]
    k = w / np.maximum(th[:, :, 0], 1e-300)
    Kx = np.zeros((len(w), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx = Kx - np.swapaxes(Kx, 1, 2)
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def _poses_at(R, p):
    T = np.tile(np.eye(4), (len(R), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, p
    return T


def test_tf_tree_intermediate_static_frames_and_interpolation(tmp_path):
    """world -(static)-> base -(A(t), 50 Hz)-> link1 -(B, 33 Hz, other stamps)-> tool0 -(static)->
    flange, and world -(static)-> table. A turns at a constant rate about a fixed axis and moves
    linearly, so slerp/linear interpolation of it is exact: T_world_flange = S A(t) B F in closed
    form."""
    rng = np.random.default_rng(0)
    S, F = _pose_z(0.4, [0.1, 0.2, 0.3]), _pose_z(-1.1, [0.0, 0.0, 0.05])
    W = _pose_z(2.0, [3, 0, 0])
    w, v, p0 = np.array([0.3, -0.5, 0.8]), np.array([0.2, 0.1, -0.3]), np.array([0.5, 0.0, 0.4])

    def A(t):
        return _poses_at(_rodrigues(np.outer(t, w)), p0 + np.outer(t, v))

    ta = np.arange(0, 2_000_000_001, 20_000_000)  # ns after T0: 0..2 s, 50 Hz
    tb = np.arange(13_000_000, 2_100_000_000, 30_000_000)  # 0.013..2.083 s: the last ones outside A
    B = _poses_at(_rodrigues(rng.normal(size=(len(tb), 3))), rng.normal(size=(len(tb), 3)))
    start = T0 * 10**9
    bag = _Bag(tmp_path / "tree", 2)
    bag.tf(
        start, [("world", "base", S), ("tool0", "flange", F), ("world", "table", W)], static=True
    )
    events = sorted(
        [(t, "a", i) for i, t in enumerate(ta)] + [(t, "b", i) for i, t in enumerate(tb)]
    )
    for t, which, i in events:
        if which == "a":
            bag.tf(start + int(t), [("base", "link1", A(np.array([t / 1e9]))[0])])
        else:
            bag.tf(start + int(t), [("link1", "tool0", B[i])])
    bag.close()

    inside = tb <= ta[-1]
    with pytest.warns(
        UserWarning,
        match=rf"{(~inside).sum()} of {len(tb)} stamps of world->flange "
        r"dropped: TF base->link1 is known only from",
    ):
        s = jc.io.read_bag(tmp_path / "tree", ("world", "flange"))
    np.testing.assert_array_equal(s.t, (start + tb[inside]) / 1e9)  # the child's own link's stamps
    truth = S @ A(tb[inside] / 1e9) @ B[inside] @ F
    np.testing.assert_allclose(s.T, truth, rtol=0, atol=1e-12)
    # Across branches: the table's view of link1, stamped by link1's own (the nearest moving) link.
    s2 = jc.io.read_bag(tmp_path / "tree", ("table", "link1"))
    np.testing.assert_array_equal(s2.t, (start + ta) / 1e9)
    np.testing.assert_allclose(s2.T, np.linalg.inv(W) @ S @ A(ta / 1e9), rtol=0, atol=1e-12)
    # Statics only: one pose. max_gap: A's 20 ms gaps exceed 15 ms, so every stamp of B is dropped.
    s3 = jc.io.read_bag(tmp_path / "tree", ("table", "base"))
    assert len(s3) == 1
    np.testing.assert_allclose(s3.T[0], np.linalg.inv(W) @ S, atol=1e-12)
    with (
        pytest.raises(ValueError, match="no stamp of base->tool0 falls inside"),
        pytest.warns(UserWarning, match="gaps over 0.015 s"),
    ):
        jc.io.read_bag(tmp_path / "tree", ("base", "tool0"), max_gap=0.015)


# ---------------------------------------------------------------------------------------------
# Cell 2: the same hand-eye cell in smooth motion for 20 s: robot TF at 50 Hz, camera detections
# of the target at 30 Hz, stamped by a clock OFFSET late (the --align case), and damaged copies.

OFFSET = 0.04  # s: the camera stamps each instant OFFSET s later than the robot does


def _write_stream(path, cell, ros, chunk=None, abort_after=None, zstd=False):
    X, Y, C0 = cell["X"], cell["Y"], cell["C"][0]

    def C_of(t):  # the camera orbits the target origin (angular-speed bursts, as in test_io)
        wv = np.stack(
            [np.sin(1.3 * t) * np.exp(np.sin(0.7 * t)), np.cos(0.9 * t), np.sin(2.1 * t) ** 3], -1
        )
        return C0 @ _poses_at(_rodrigues(0.3 * wv), np.zeros((len(t), 3)))

    tr = np.arange(1000) * 20_000_000  # ns after T0
    tc = 300_000_000 + np.arange(580) * 33_333_333
    G = Y @ np.linalg.inv(C_of(tr / 1e9)) @ np.linalg.inv(X)
    C = C_of(tc / 1e9)
    start = T0 * 10**9
    b = _Bag(path, ros, chunk=chunk, zstd=zstd)
    events = sorted(
        [(t, 0, i) for i, t in enumerate(tr)] + [(t + OFFSET * 1e9, 1, i) for i, t in enumerate(tc)]
    )
    for n, (t, which, i) in enumerate(events):
        if abort_after is not None and n == abort_after:
            b.w.abort()  # the recorder was killed: no index
            return path
        if which == 0:
            b.tf(start + int(t), [("base_link", "tool0", G[i])])
        else:
            b.pose("/aruco/pose", start + int(t), "camera", C[i])
    b.close()
    return path


@pytest.fixture(scope="module")
def streams(cell, tmp_path_factory):
    d = tmp_path_factory.mktemp("streams")
    return {
        "ros1": _write_stream(d / "s.bag", cell, 1, chunk=16384),
        "mcap": _write_stream(d / "s_mcap", cell, 2),
        "zstd": _write_stream(d / "s_zstd", cell, 2, zstd=True),
        "active": _write_stream(d / "s.bag.active", cell, 1, chunk=16384, abort_after=900),
    }


def test_cli_align_estimates_the_offset(streams, cell, tmp_path, capsys):
    out = tmp_path / "r.json"
    args = [
        "calibrate",
        "hand-eye",
        "--bag",
        str(streams["ros1"]),
        "--robot-frames",
        "base_link:tool0",
        "--sensor-topic",
        "/aruco/pose",
        "--max-poses",
        str(N_STATIONS),
        "--json",
        str(out),
    ]
    assert jc.cli.main([*args, "--align"]) == 0, capsys.readouterr().err
    doc = json.loads(out.read_text())
    assert abs(doc["time_offset_s"] - OFFSET) < 0.003
    err_aligned = np.abs(np.array(doc["X"]) - cell["X"]).max()
    assert jc.cli.main(args) == 0  # at zero offset the pairs are 40 ms apart
    err_plain = np.abs(np.array(json.loads(out.read_text())["X"]) - cell["X"]).max()
    assert err_aligned < 2e-3 and err_plain > 5 * err_aligned, (err_aligned, err_plain)


@pytest.mark.parametrize("kind", ["ros1", "mcap", "zstd"])
def test_truncated_bag_reads_what_it_can_and_says_so(streams, kind, tmp_path):
    import shutil

    full = jc.io.read_bag(streams[kind], ("base_link", "tool0"))
    assert len(full) == 1000
    if kind == "ros1":
        cut = tmp_path / "cut.bag"
        data = streams[kind].read_bytes()
    else:
        cut = tmp_path / "cut"
        shutil.copytree(streams[kind], cut)
        data = next(cut.glob("*.mcap")).read_bytes()
    target = cut if kind == "ros1" else next(cut.glob("*.mcap"))
    target.write_bytes(data[: int(0.55 * len(data))])
    with pytest.warns(
        jc.io.BagTruncatedWarning, match=r"read \d+ messages from t = 1700000000.000 s"
    ):
        part = jc.io.read_bag(cut, ("base_link", "tool0"))
    # zstd decodes whole blocks (128 KiB) only: less of a cut compressed chunk comes back.
    assert (0.05 if kind == "zstd" else 0.35) * len(full) < len(part) < 0.75 * len(full)
    np.testing.assert_array_equal(part.t, full.t[: len(part)])
    np.testing.assert_array_equal(part.T, full.T[: len(part)])
    with pytest.warns(jc.io.BagTruncatedWarning):
        info = jc.io.bag_info(cut)
    assert info.truncated and "TRUNCATED" in info.summary()


def test_unindexed_bag_of_a_killed_recorder(streams):
    with pytest.warns(jc.io.BagTruncatedWarning, match="not indexed"):
        s = jc.io.read_bag(streams["active"], ("base_link", "tool0"))
    full = jc.io.read_bag(streams["ros1"], ("base_link", "tool0"))
    assert 0 < len(s) < 900  # what the written chunks hold; the open one died with the recorder
    np.testing.assert_array_equal(s.T, full.T[: len(s)])


def test_ros2_without_metadata_and_a_cut_sqlite_bag(bags, cell, tmp_path):
    import shutil

    # A killed ros2 recorder leaves its storage file without metadata.yaml: read it directly.
    for kind, suffix in (("mcap", ".mcap"), ("db3", ".db3")):
        (tmp_path / kind).mkdir()
        shutil.copy(next(bags[kind].glob("*" + suffix)), tmp_path / kind)
        s = jc.io.read_bag(tmp_path / kind, ("base_link", "tool0"))
        np.testing.assert_allclose(s.T, cell["G"], atol=1e-12)
    # sqlite cannot open a cut database at all: one clear error naming the file.
    db = next((tmp_path / "db3").glob("*.db3"))
    db.write_bytes(db.read_bytes()[: len(db.read_bytes()) // 2])
    with pytest.raises(
        ValueError, match=rf"cannot read the ROS 2 sqlite3 bag {db.name}: .*malformed"
    ):
        jc.io.read_bag(tmp_path / "db3", ("base_link", "tool0"))
