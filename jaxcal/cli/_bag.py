"""``jaxcal bag info`` and the ``--bag`` input of ``jaxcal calibrate hand-eye`` (ROS 1 / ROS 2 bags,
read with the optional ``rosbags`` package: ``pip install jaxcal[ros]``)."""

from __future__ import annotations

import sys


def add_bag_parser(sub) -> None:
    """``jaxcal bag info BAG``."""
    bag = sub.add_parser("bag", help="inspect ROS 1 / ROS 2 bags (needs: pip install jaxcal[ros])")
    bag_sub = bag.add_subparsers(dest="bag_command", required=True, metavar="COMMAND")
    info = bag_sub.add_parser(
        "info",
        help="topics (type, count, rate, duration) and TF frames (parent->child, static or not)",
        description="List a bag's topics and its TF links: what --robot-frames, --sensor-frames "
        "and --sensor-topic of `jaxcal calibrate hand-eye --bag` can name.",
    )
    info.add_argument("bag", help="a ROS 1 .bag, a ROS 2 bag directory, or an .mcap file")
    info.set_defaults(run=run_bag_info)


def add_hand_eye_bag_options(he) -> None:
    """The ``--bag`` options of ``jaxcal calibrate hand-eye``."""
    g = he.add_argument_group(
        "ROS bag input (instead of --robot/--sensor; lengths in metres; the robot stream is "
        "interpolated at the sensor's stamps, at zero time offset unless --align estimates one)"
    )
    g.add_argument("--bag", metavar="BAG", help="ROS 1 .bag, ROS 2 bag directory or .mcap")
    g.add_argument(
        "--robot-frames",
        metavar="BASE:GRIPPER",
        help="TF frames of T_base_gripper, e.g. base_link:tool0",
    )
    g.add_argument(
        "--robot-topic",
        metavar="TOPIC",
        help="or a PoseStamped/TransformStamped/Odometry topic of T_base_gripper",
    )
    g.add_argument(
        "--sensor-frames",
        metavar="CAMERA:TARGET",
        help="TF frames of T_cam_target, e.g. camera:target",
    )
    g.add_argument(
        "--sensor-topic",
        metavar="TOPIC",
        help="or a PoseStamped/TransformStamped/Odometry topic of T_cam_target, e.g. /aruco/pose",
    )


def load_bag_streams(args):
    """``(robot, sensor)`` :class:`~jaxcal.io.PoseSeries` from ``args.bag`` in one pass."""
    from ..io import _bag

    if args.robot is not None or args.sensor is not None:
        raise ValueError("give either --bag or --robot/--sensor pose files, not both")
    if args.unit not in ("", "m"):
        raise ValueError(f"a ROS bag is in metres (REP 103); --unit {args.unit} does not apply")
    requests = []
    for side, frames, topic in (
        ("robot", args.robot_frames, args.robot_topic),
        ("sensor", args.sensor_frames, args.sensor_topic),
    ):
        if (frames is None) == (topic is None):
            raise ValueError(f"--bag needs exactly one of --{side}-frames and --{side}-topic")
        requests.append(_bag._Request(frames=frames, topic=topic))
    try:
        return _bag._read_many(args.bag, requests)
    except ImportError as exc:  # the CLI reports it like any other bad input
        raise ValueError(str(exc)) from None


def run_bag_info(args) -> int:
    from ..io import bag_info

    try:
        print(bag_info(args.bag).summary())
    except ImportError as exc:
        print(f"jaxcal bag info: {exc}", file=sys.stderr)
        return 1
    return 0


__all__ = ["add_bag_parser", "add_hand_eye_bag_options", "load_bag_streams", "run_bag_info"]
