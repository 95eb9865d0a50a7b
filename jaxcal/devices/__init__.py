"""Live data from calibration hardware: decoders, serial sessions, a crash-safe recorder, simulators.

Three layers, each usable alone: pure incremental decoders (``feed(bytes) -> records``, never raising
on garbage), serial transports (``serial.serial_for_url``: a device path, a pty path or ``loop://``)
and sessions (handshake, timeouts, retries, reconnect, clean stop). Imports numpy, pyserial and the
standard library only, never jax, so a recorder starts fast.
"""

from ._ild1700 import (
    DAT_OUT_OFF,
    DAT_OUT_ON,
    GET_INFO,
    ILD1700_ERRORS,
    ILD1700Decoder,
    ILD1700Reading,
    encode_ild1700,
    ild1700_command,
    ild1700_distance_mm,
    ild1700_raw_from_distance,
)
from ._ndi import (
    NDI_ERRORS,
    NDIDecoder,
    NDIFrame,
    NDIHandle,
    NDIReply,
    crc16,
    encode_bx,
    encode_ndi_reply,
    encode_tx,
)
from ._recorder import Recorder, read_recording
from ._robot_stream import (
    CONVENTIONS,
    RobotPose,
    RobotStreamDecoder,
    encode_robot_pose,
    euler_to_matrix,
    matrix_to_euler,
)

__all__ = [
    "DAT_OUT_OFF",
    "DAT_OUT_ON",
    "GET_INFO",
    "ILD1700_ERRORS",
    "ILD1700Decoder",
    "ILD1700Reading",
    "encode_ild1700",
    "ild1700_command",
    "ild1700_distance_mm",
    "ild1700_raw_from_distance",
    "NDI_ERRORS",
    "NDIDecoder",
    "NDIFrame",
    "NDIHandle",
    "NDIReply",
    "crc16",
    "encode_bx",
    "encode_ndi_reply",
    "encode_tx",
    "Recorder",
    "read_recording",
    "CONVENTIONS",
    "RobotPose",
    "RobotStreamDecoder",
    "encode_robot_pose",
    "euler_to_matrix",
    "matrix_to_euler",
]

from ._transport import DeviceError, Sample, SerialLink  # noqa: E402
from ._session import Session  # noqa: E402
from ._ild1700_session import ILD1700  # noqa: E402
from ._polaris_session import NDIError, PolarisTracker  # noqa: E402
from ._robot_session import RobotPoseStream  # noqa: E402

__all__ += ["DeviceError", "Sample", "SerialLink", "Session", "ILD1700", "NDIError", "PolarisTracker",
            "RobotPoseStream"]
from ._record import record  # noqa: E402
from ._collect import (  # noqa: E402
    collect_hand_eye,
    collect_laser,
    device_clock,
    distances_from_recording,
    interpolate_poses,
    pair_pose_distance,
    pair_poses,
    poses_from_recording,
    save_points,
    save_poses,
)
from ._quat import matrix_from_quaternion, pose_from_quaternion, quaternion_from_matrix  # noqa: E402

__all__ += ["record", "collect_hand_eye", "collect_laser", "device_clock", "distances_from_recording", "interpolate_poses",
            "pair_pose_distance", "pair_poses", "poses_from_recording", "save_points", "save_poses",
            "matrix_from_quaternion", "pose_from_quaternion", "quaternion_from_matrix"]
