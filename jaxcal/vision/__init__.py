"""Camera and target observations: targets, detection (OpenCV, optional), a pinhole + Brown-Conrady
camera in JAX, camera calibration, reprojection hand-eye and simulators (docs/vision.md)."""

from ._calibrate import CameraCalibration, calibrate_camera
from ._camera import PARAM_NAMES, Camera
from ._camera_file import load_camera, save_camera
from ._data import RCTDataset, load_rct_charuco
from ._detect import Observations, detect, load_images
from ._handeye import ReprojectionHandEyeResult, reprojection_hand_eye, reprojection_robot_world
from ._pnp import PnPResult, homography, solve_pnp
from ._render import board_image, render_images
from ._simulate import VisionHandEyeProblem, default_camera, hand_eye_cell, simulate_corners, views
from ._targets import Target, charuco, chessboard, circle_grid, parse_target

__all__ = [
    "Camera",
    "PARAM_NAMES",
    "Target",
    "chessboard",
    "charuco",
    "circle_grid",
    "parse_target",
    "homography",
    "solve_pnp",
    "PnPResult",
    "CameraCalibration",
    "calibrate_camera",
    "Observations",
    "detect",
    "load_images",
    "load_camera",
    "save_camera",
    "render_images",
    "board_image",
    "load_rct_charuco",
    "RCTDataset",
    "reprojection_hand_eye",
    "reprojection_robot_world",
    "ReprojectionHandEyeResult",
    "simulate_corners",
    "hand_eye_cell",
    "VisionHandEyeProblem",
    "default_camera",
    "views",
]
