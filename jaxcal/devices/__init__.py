"""Live data from calibration hardware: decoders, serial sessions, a crash-safe recorder,
collectors.

Three layers, each usable alone:

1. pure incremental decoders, ``feed(bytes) -> records``, never raising on garbage and counting
   dropped bytes and bad checksums: :class:`ILD1700Decoder`, :class:`NDIDecoder`,
   :class:`RobotStreamDecoder`;
2. a transport, :class:`SerialLink` on ``serial.serial_for_url`` (a device path, a pty path,
   ``loop://``, ``socket://``);
3. sessions with handshakes, timeouts, retries, reconnect and a clean stop: :class:`ILD1700`,
   :class:`PolarisTracker`, :class:`RobotPoseStream`, yielding :class:`Sample` (host time, device
   frame counter, record).

:class:`Recorder` writes samples as JSON lines, fsynced in batches; :func:`record` runs several
sessions into one; the collectors pair streams by time and write the pose and point files that
``jaxcal calibrate`` reads. Simulators serving pseudo-terminals are in :mod:`jaxcal.devices.sim`.

Units: lengths in mm, angles in degrees on the wire (radians nowhere here), times in seconds since
the Unix epoch. This package imports numpy, pyserial and the standard library only, never JAX.
"""

from ._collect import (
    average_pose,
    collect_hand_eye,
    collect_laser,
    device_clock,
    distances_from_recording,
    find_stations,
    interpolate_poses,
    pair_pose_distance,
    pair_poses,
    poses_from_recording,
    save_points,
    save_poses,
)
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
from ._ild1700_session import ILD1700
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
from ._polaris_session import NDIError, PolarisTracker
from ._quat import matrix_from_quaternion, pose_from_quaternion, quaternion_from_matrix
from ._record import record
from ._recorder import Recorder, read_recording
from ._robot_session import RobotPoseStream
from ._robot_stream import (
    CONVENTIONS,
    RobotPose,
    RobotStreamDecoder,
    encode_robot_pose,
    euler_to_matrix,
    matrix_to_euler,
)
from ._session import Session
from ._transport import DeviceError, PortBusyError, Sample, SerialLink

__all__ = [
    # ILD1700 laser
    "ILD1700",
    "ILD1700Decoder",
    "ILD1700Reading",
    "ILD1700_ERRORS",
    "DAT_OUT_OFF",
    "DAT_OUT_ON",
    "GET_INFO",
    "encode_ild1700",
    "ild1700_command",
    "ild1700_distance_mm",
    "ild1700_raw_from_distance",
    # NDI tracker
    "PolarisTracker",
    "NDIDecoder",
    "NDIFrame",
    "NDIHandle",
    "NDIReply",
    "NDIError",
    "NDI_ERRORS",
    "crc16",
    "encode_bx",
    "encode_ndi_reply",
    "encode_tx",
    # robot pose stream
    "RobotPoseStream",
    "RobotStreamDecoder",
    "RobotPose",
    "CONVENTIONS",
    "encode_robot_pose",
    "euler_to_matrix",
    "matrix_to_euler",
    # sessions, transport, recording
    "Session",
    "Sample",
    "SerialLink",
    "DeviceError",
    "PortBusyError",
    "Recorder",
    "read_recording",
    "record",
    # collectors and files
    "poses_from_recording",
    "distances_from_recording",
    "device_clock",
    "interpolate_poses",
    "find_stations",
    "average_pose",
    "pair_poses",
    "pair_pose_distance",
    "collect_hand_eye",
    "collect_laser",
    "save_poses",
    "save_points",
    "quaternion_from_matrix",
    "matrix_from_quaternion",
    "pose_from_quaternion",
]
