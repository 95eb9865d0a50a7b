"""Simulators with ground truth: robots, sensors, noise and scenes for every calibration problem."""

from ._arm import (
    SerialArm,
    latin_hypercube,
    perturb_poses,
    random_joint_configurations,
    random_poses_in_box,
    tracker_noise,
    ur5,
)
from ._cells import (
    MultiRobotCell,
    RobotWorldCell,
    multi_robot_cell,
    robot_world_cell,
    sensor_noise,
    view_poses,
)
from ._geometry import (
    ILD1700_NOISE,
    ILD1700_RANGE,
    POLARIS_NOISE_RMS,
    GrooveScene,
    LaserScan,
    ProbeSession,
    cube_corner_points,
    cylinder_points,
    groove_plate,
    groove_probe_session,
    laser_poses,
    laser_scan,
    line_points,
    pivot_poses,
    plane_points,
    sphere_points,
)
from ._handeye import HandEyeProblem, add_pose_noise, hand_eye_problem
from ._kinematics import (
    PlaneScene,
    joint_configurations,
    plane_contacts,
    robot_with_errors,
    tracker_points,
    tracker_poses,
)
from ._parallel import (
    ParallelDataset,
    ParallelRobot,
    euler_xyz,
    parallel_robot_dataset,
)

__all__ = [
    # hand-eye problems and multi-robot cells
    "HandEyeProblem",
    "hand_eye_problem",
    "add_pose_noise",
    "RobotWorldCell",
    "robot_world_cell",
    "MultiRobotCell",
    "multi_robot_cell",
    "sensor_noise",
    "view_poses",
    # geometry scenes
    "line_points",
    "plane_points",
    "sphere_points",
    "cylinder_points",
    "cube_corner_points",
    "GrooveScene",
    "groove_plate",
    "ProbeSession",
    "groove_probe_session",
    "pivot_poses",
    "LaserScan",
    "laser_poses",
    "laser_scan",
    "POLARIS_NOISE_RMS",
    "ILD1700_RANGE",
    "ILD1700_NOISE",
    # robots
    "SerialArm",
    "ur5",
    "latin_hypercube",
    "random_joint_configurations",
    "random_poses_in_box",
    "perturb_poses",
    "tracker_noise",
    "ParallelRobot",
    "ParallelDataset",
    "parallel_robot_dataset",
    "euler_xyz",
    # kinematic calibration data
    "robot_with_errors",
    "joint_configurations",
    "tracker_poses",
    "tracker_points",
    "PlaneScene",
    "plane_contacts",
]
