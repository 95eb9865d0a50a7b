"""Pose and point files, published data-set readers, and stream alignment."""

from ._align import (
    AlignedPoses,
    align_streams,
    estimate_time_offset,
    interpolate_poses,
    select_spread_poses,
)
from ._bag import BagInfo, BagTruncatedWarning, CameraInfo, bag_info, read_bag
from ._posefile import PoseFileError, PoseSeries, load_points, load_poses, save_poses
from ._readers import from_rt, load_ethz, load_visp_yaml

__all__ = [
    "PoseSeries",
    "PoseFileError",
    "load_poses",
    "save_poses",
    "load_points",
    "load_ethz",
    "load_visp_yaml",
    "from_rt",
    "align_streams",
    "estimate_time_offset",
    "interpolate_poses",
    "select_spread_poses",
    "AlignedPoses",
    "read_bag",
    "bag_info",
    "BagInfo",
    "CameraInfo",
    "BagTruncatedWarning",
]
