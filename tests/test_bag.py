"""ROS 1 / ROS 2 bags: written here with rosbags' own writers from jaxcal.sim cells with ground truth,
read back with jaxcal.io.read_bag (TF chains, pose topics, CameraInfo), damaged, and fed to the CLI."""

import json
import sys
import warnings

import jax
import numpy as np
import pytest

import jaxcal as jc
from jaxcal.lie import se3, so3

rosbags = pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from rosbags.typesys import get_types_from_msg  # noqa: E402

STORES = {1: get_typestore(Stores.ROS1_NOETIC), 2: get_typestore(Stores.ROS2_HUMBLE)}
# Noetic's store has no tf2_msgs; its definition is one line (tf2_msgs/msg/TFMessage.msg).
STORES[1].register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                      "tf2_msgs/msg/TFMessage"))
T0 = 1_700_000_000  # an epoch-sized start, as real bags have (s)
_quat = jax.jit(so3.from_matrix)
K_TRUE = np.array([[610.5, 0.0, 321.25], [0.0, 611.0, 239.5], [0.0, 0.0, 1.0]])
D_TRUE = np.array([0.11, -0.23, 0.001, -0.002, 0.05])


class _Bag:
    """A bag being written: ``add(topic, t_ns, msg)``; ``tf(t_ns, [(parent, child, T)], static)``."""

    def __init__(self, path, ros: int, storage: str = "mcap", chunk: int | None = None):
        self.ros, self.ts = ros, STORES[ros]
        self.types = self.ts.types
        if ros == 1:
            self.w = Writer1(path)
            if chunk:
                self.w.chunk_threshold = chunk
        else:
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer2(path, version=9, storage_plugin=plugin)
        self.w.open()
        self.conns = {}

    def _conn(self, topic, msgtype):
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.ts)
        return self.conns[topic]

    def header(self, t_ns, frame):
        stamp = self.types["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        H = self.types["std_msgs/msg/Header"]
        return H(seq=0, stamp=stamp, frame_id=frame) if self.ros == 1 else H(stamp=stamp, frame_id=frame)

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
        tr = g["geometry_msgs/msg/Transform"](translation=g["geometry_msgs/msg/Vector3"](*p), rotation=Q)
        return g["geometry_msgs/msg/TransformStamped"](header=self.header(t_ns, parent),
                                                        child_frame_id=child, transform=tr)

    def tf(self, t_ns, links, static=False):
        msg = self.types["tf2_msgs/msg/TFMessage"](
            transforms=[self.transform_stamped(t_ns, p, c, T) for p, c, T in links])
        self.add("/tf_static" if static else "/tf", t_ns, msg)

    def pose(self, topic, t_ns, frame, T):
        g = self.types
        Q, p = self._qp(T)
        pose = g["geometry_msgs/msg/Pose"](position=g["geometry_msgs/msg/Point"](*p), orientation=Q)
        self.add(topic, t_ns, g["geometry_msgs/msg/PoseStamped"](header=self.header(t_ns, frame), pose=pose))

    def odometry(self, topic, t_ns, frame, child, T):
        g = self.types
        Q, p = self._qp(T)
        pose = g["geometry_msgs/msg/Pose"](position=g["geometry_msgs/msg/Point"](*p), orientation=Q)
        pwc = g["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))
        twist = g["geometry_msgs/msg/TwistWithCovariance"](
            twist=g["geometry_msgs/msg/Twist"](linear=g["geometry_msgs/msg/Vector3"](0, 0, 0),
                                               angular=g["geometry_msgs/msg/Vector3"](0, 0, 0)),
            covariance=np.zeros(36))
        self.add(topic, t_ns, g["nav_msgs/msg/Odometry"](header=self.header(t_ns, frame),
                                                         child_frame_id=child, pose=pwc, twist=twist))

    def camera_info(self, topic, t_ns, frame):
        g = self.types
        P = np.hstack([K_TRUE, np.zeros((3, 1))]).ravel()
        names = ("D", "K", "R", "P") if self.ros == 1 else ("d", "k", "r", "p")
        roi = g["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                    do_rectify=False)
        kw = dict(zip(names, (D_TRUE, K_TRUE.ravel(), np.eye(3).ravel(), P)))
        msg = g["sensor_msgs/msg/CameraInfo"](header=self.header(t_ns, frame), height=480, width=640,
                                              distortion_model="plumb_bob", binning_x=0, binning_y=0,
                                              roi=roi, **kw)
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
    A = np.asarray(se3.random(jax.random.PRNGKey(8), (N_STATIONS,), translation_scale=0.5))
    S = np.asarray(se3.exp(np.array([0.0, 0.0, 0.3, 1.0, 2.0, 0.0])))
    t_ns = T0 * 10**9 + DT_NS * np.arange(N_STATIONS)
    return dict(G=G, C=C, A=A, S=S, t_ns=t_ns, X=np.asarray(p.X))


def _write_cell(path, cell, ros, storage="mcap"):
    b = _Bag(path, ros, storage)
    b.tf(int(cell["t_ns"][0]) - 10**9, [("world", "base_link", cell["S"])], static=True)
    b.camera_info("/camera/camera_info", int(cell["t_ns"][0]), "camera")
    for i, t in enumerate(cell["t_ns"]):
        t = int(t)
        A = cell["A"][i]
        b.tf(t, [("base_link", "link1", A), ("link1", "tool0", np.asarray(se3.inverse(A)) @ cell["G"][i])])
        b.tf(t + 1000, [("camera", "target", cell["C"][i])])  # detections 1 us later, another message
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
    # Up the tree and down again: tool0 -> world -> ... no: tool0 seen from link1's sibling path.
    inv = jc.io.read_bag(bags[kind], ("tool0", "world"))
    np.testing.assert_allclose(inv.T, np.asarray(se3.inverse(S @ G)), atol=1e-12)
    sensor = jc.io.read_bag(bags[kind], ("camera", "target"))
    np.testing.assert_allclose(sensor.T, C, atol=1e-12)
    np.testing.assert_allclose(sensor.t - t_true, 1e-6, atol=1e-6)
    topic = jc.io.read_bag(bags[kind], topic="/aruco/pose")
    np.testing.assert_allclose(topic.T, C, atol=1e-12)
    np.testing.assert_allclose(jc.io.read_bag(bags[kind], topic="/odom").T, G, atol=1e-12)
    cam = jc.io.read_bag(bags[kind], camera_info="/camera/camera_info")
    np.testing.assert_array_equal(cam.K, K_TRUE)
    np.testing.assert_array_equal(cam.distortion, D_TRUE)
    assert (cam.width, cam.height, cam.distortion_model, cam.frame_id) == (640, 480, "plumb_bob", "camera")
