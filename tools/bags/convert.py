"""Convert deserialized ROS messages to berth records (pure functions, no I/O).

Messages are the dataclass instances rosbags deserializes to; ROS1 and ROS2 look the same
there (`header.stamp.sec`, `.nanosec`), so one converter serves both.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tags.family import APRILTAG3_CENTRE_OFFSET_PX, apriltag3_to_official, official_to_apriltag3
from tags.frames import pose3_from_tq
from tags.types import (
    CameraInfo,
    FloatArray,
    GpsFix,
    ImageFrame,
    ImuSample,
    OdometryMeasurement,
    Pose3,
    StateEstimate,
    TagCornerDetection,
    TagDetections,
    TagPoseDetection,
    TruthPose,
    all_finite,
)
from tools.bags.covariance import covariance_gtsam_from_ros, covariance_ros_from_gtsam
from tools.bags.images import decode_raw_image
from tools.bags.records import StampedPath, TransformRecord

__all__ = [
    "APRILTAG_MSG_CORNER_OFFSET_PX",
    "UnusableMessageError",
    "alvar_stamp_and_frame",
    "apriltag_msg_corners_from_official",
    "camera_info_from_msg",
    "covariance_gtsam_from_ros",
    "covariance_ros_from_gtsam",
    "detections_from_alvar",
    "detections_from_apriltag",
    "estimate_from_msg",
    "gps_from_navsatfix",
    "image_from_msg",
    "imu_from_msg",
    "odometry_from_msg",
    "official_corners_from_apriltag_msg",
    "path_from_msg",
    "pose3_from_msg",
    "stamp_ns_of",
    "transforms_from_tf",
    "truth_from_msg",
]

Msg = Any
"""A message instance from a rosbags typestore (generated dataclasses, no stubs)."""

# apriltag_msgs carries what apriltag_ros (AprilRobotics, the detector TagSLAM uses)
# returns: corners BL, BR, TR, TL, pixel centres at (0.5, 0.5) (checked on tagslam_test).
# tags.family owns that convention for AprilTag 3 and apriltag_msgs alike.
APRILTAG_MSG_CORNER_OFFSET_PX = APRILTAG3_CENTRE_OFFSET_PX
"""apriltag_msgs pixel minus OpenCV pixel (tags.family.APRILTAG3_CENTRE_OFFSET_PX)."""

# NavSatStatus.STATUS_NO_FIX: the receiver has no position, whatever the fields say.
_STATUS_NO_FIX = -1


class UnusableMessageError(ValueError):
    """A message that is well-formed but unusable (NaN, no fix, ...); `reason` says why."""

    def __init__(self, reason: str, detail: str = "") -> None:
        """Record the reason (a short key such as `nan` or `no_fix`) and the bad value."""
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


def stamp_ns_of(time_msg: Msg) -> int:
    """Return a builtin_interfaces/Time (or ROS1 time) as integer nanoseconds.

    Args:
        time_msg: a message with `sec` and `nanosec`.

    Returns:
        sec * 1e9 + nanosec, ns.
    """
    return int(time_msg.sec) * 1_000_000_000 + int(time_msg.nanosec)


def _vec3(msg: Msg) -> FloatArray:
    return np.array([msg.x, msg.y, msg.z], dtype=float)


def _quat_xyzw(msg: Msg) -> FloatArray:
    return np.array([msg.x, msg.y, msg.z, msg.w], dtype=float)


def pose3_from_msg(position: Msg, orientation: Msg) -> Pose3:
    """Build a Pose3 from a geometry_msgs Point/Vector3 and Quaternion.

    Args:
        position: translation message (x, y, z), m.
        orientation: quaternion message (x, y, z, w); normalised here.

    Returns:
        The pose as a `gtsam.Pose3`.

    Raises:
        UnusableMessageError: `nan` if any value is not finite or the quaternion has zero norm.
    """
    t = _vec3(position)
    q = _quat_xyzw(orientation)
    if not all_finite(t, q) or math.hypot(*q) < 1e-9:
        raise UnusableMessageError("nan")
    return pose3_from_tq(t, q)


def image_from_msg(msg: Msg, stamp_ns: int, compressed: bool) -> ImageFrame:
    """Wrap a sensor_msgs Image or CompressedImage as an ImageFrame.

    Compressed data stays encoded (`ImageFrame.encoded`, decode with `decode_image`); raw
    data is decoded now, which is a reshape and at most a colour conversion.

    Args:
        msg: the image message.
        stamp_ns: the stamp chosen for it, ns.
        compressed: True for sensor_msgs/CompressedImage.

    Returns:
        The frame (pixels set for raw images, `encoded` set for compressed ones).

    Raises:
        ImageDecodeError: a raw image with an unsupported encoding or short data.
    """
    frame_id = str(msg.header.frame_id)
    if compressed:
        return ImageFrame(stamp_ns, None, bytes(msg.data), frame_id)
    pixels = decode_raw_image(
        bytes(msg.data), int(msg.width), int(msg.height), str(msg.encoding),
        int(msg.step), bool(msg.is_bigendian), where=f"{frame_id} at {stamp_ns * 1e-9:.9f} s",
    )
    return ImageFrame(stamp_ns, pixels, None, frame_id)


def camera_info_from_msg(msg: Msg) -> CameraInfo:
    """Convert sensor_msgs/CameraInfo (ROS1 `K`/`D` or ROS2 `k`/`d` field names).

    Args:
        msg: the CameraInfo message.

    Returns:
        The intrinsics, frame_id from the header.
    """
    K = getattr(msg, "K", None)
    D = getattr(msg, "D", None)
    return CameraInfo(
        width=int(msg.width),
        height=int(msg.height),
        K=np.asarray(msg.k if K is None else K, dtype=float).reshape(3, 3),
        D=np.asarray(msg.d if D is None else D, dtype=float).copy(),
        distortion_model=str(msg.distortion_model),
        frame_id=str(msg.header.frame_id),
    )


# No IMU a boat carries reads this much (consumer MEMS parts saturate near 16 g and
# 35 rad/s); a larger value is a driver or recording fault, and one such sample is
# enough to wreck the preintegration.
IMU_MAX_ACCEL_MPS2 = 1000.0
IMU_MAX_GYRO_RADPS = 100.0


def _fmt(vec: FloatArray) -> str:
    return "(" + ", ".join(f"{v:.6g}" for v in vec) + ")"


def imu_from_msg(msg: Msg, stamp_ns: int) -> ImuSample:
    """Convert sensor_msgs/Imu (with the driver's orientation when it publishes one).

    Args:
        msg: the Imu message.
        stamp_ns: the stamp chosen for it, ns.

    Returns:
        The sample, m/s^2 and rad/s in the message's frame.

    Raises:
        UnusableMessageError: `nan` for non-finite rates or accelerations, `absurd` beyond
            `IMU_MAX_ACCEL_MPS2` / `IMU_MAX_GYRO_RADPS`; `no_data` when the covariance's
            first element is -1, ROS's mark for "this field is not filled".
    """
    accel = _vec3(msg.linear_acceleration)
    gyro = _vec3(msg.angular_velocity)
    if msg.linear_acceleration_covariance[0] == -1 or msg.angular_velocity_covariance[0] == -1:
        raise UnusableMessageError("no_data")
    if not all_finite(accel, gyro):
        raise UnusableMessageError("nan", f"linear_acceleration {_fmt(accel)}, "
                                   f"angular_velocity {_fmt(gyro)}")
    if max(map(abs, accel.tolist())) > IMU_MAX_ACCEL_MPS2:
        raise UnusableMessageError("absurd", f"linear_acceleration {_fmt(accel)} m/s^2 "
                                   f"(beyond {IMU_MAX_ACCEL_MPS2:g})")
    if max(map(abs, gyro.tolist())) > IMU_MAX_GYRO_RADPS:
        raise UnusableMessageError("absurd", f"angular_velocity {_fmt(gyro)} rad/s "
                                   f"(beyond {IMU_MAX_GYRO_RADPS:g})")
    orientation, orientation_cov = _imu_orientation(msg)
    return ImuSample(stamp_ns, accel, gyro, orientation, orientation_cov)


def _imu_orientation(msg: Msg) -> tuple[FloatArray | None, FloatArray | None]:
    # ROS marks "no orientation" with covariance[0] = -1; a zero quaternion is no
    # orientation either (drivers that never fill it).
    if msg.orientation_covariance[0] == -1:
        return None, None
    q = _quat_xyzw(msg.orientation)
    cov = np.asarray(msg.orientation_covariance, dtype=float).reshape(3, 3)
    if not all_finite(q) or math.hypot(*q) < 1e-9 or not np.all(np.isfinite(cov)):
        return None, None
    return q / np.linalg.norm(q), cov


def odometry_from_msg(msg: Msg, stamp_ns: int) -> OdometryMeasurement:
    """Convert nav_msgs/Odometry to an odometry input (pose, body twist, covariances).

    Args:
        msg: the Odometry message.
        stamp_ns: the stamp chosen for it, ns.

    Returns:
        The measurement, covariances kept in ROS order.

    Raises:
        UnusableMessageError: `nan` for a non-finite pose or twist.
    """
    T = pose3_from_msg(msg.pose.pose.position, msg.pose.pose.orientation)
    linear = _vec3(msg.twist.twist.linear)
    angular = _vec3(msg.twist.twist.angular)
    if not (np.all(np.isfinite(linear)) and np.all(np.isfinite(angular))):
        raise UnusableMessageError("nan")
    return OdometryMeasurement(
        stamp_ns, T, np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6).copy(),
        linear, angular, np.asarray(msg.twist.covariance, dtype=float).reshape(6, 6).copy(),
        str(msg.header.frame_id), str(msg.child_frame_id))


def gps_from_navsatfix(msg: Msg, stamp_ns: int) -> GpsFix:
    """Convert sensor_msgs/NavSatFix; unknown covariance (type 0) becomes NaN.

    Args:
        msg: the NavSatFix message.
        stamp_ns: the stamp chosen for it, ns.

    Returns:
        The fix, degrees and metres, ENU covariance in m^2.

    Raises:
        UnusableMessageError: `no_fix` for STATUS_NO_FIX, `nan` for a non-finite latitude/longitude.
    """
    if int(msg.status.status) == _STATUS_NO_FIX:
        raise UnusableMessageError("no_fix")
    lat, lon, alt = float(msg.latitude), float(msg.longitude), float(msg.altitude)
    if not (math.isfinite(lat) and math.isfinite(lon)):
        raise UnusableMessageError("nan")
    covariance = np.asarray(msg.position_covariance, dtype=float).reshape(3, 3)
    if int(msg.position_covariance_type) == 0:
        covariance = np.full((3, 3), np.nan)
    return GpsFix(stamp_ns, lat, lon, alt, covariance)


def truth_from_msg(msg: Msg, msgtype: str, stamp_ns: int) -> TruthPose:
    """Convert a PoseStamped, PoseWithCovarianceStamped or Odometry to a TruthPose.

    Args:
        msg: the message.
        msgtype: its type name (which of the three it is).
        stamp_ns: the stamp chosen for it, ns.

    Returns:
        T_map_base as recorded (the parent frame is the message's frame_id).

    Raises:
        UnusableMessageError: `nan` for a non-finite pose.
    """
    pose = msg.pose if msgtype.endswith("/PoseStamped") else msg.pose.pose
    return TruthPose(stamp_ns, pose3_from_msg(pose.position, pose.orientation))


def estimate_from_msg(msg: Msg, msgtype: str, stamp_ns: int) -> StateEstimate:
    """Convert an Odometry or PoseWithCovarianceStamped back to a StateEstimate.

    Odometry twist is in the child (base_link) frame and becomes a map-frame velocity;
    a PoseWithCovarianceStamped carries no velocity (NaN).

    Args:
        msg: the message.
        msgtype: its type name.
        stamp_ns: the stamp chosen for it, ns.

    Returns:
        The estimate, covariance back in gtsam order (NaN when the message says unknown).

    Raises:
        UnusableMessageError: `nan` for a non-finite pose.
    """
    T = pose3_from_msg(msg.pose.pose.position, msg.pose.pose.orientation)
    covariance = covariance_gtsam_from_ros(np.asarray(msg.pose.covariance), T)
    if msgtype.endswith("/Odometry"):
        R = np.asarray(T.rotation().matrix())
        velocity_map = R @ _vec3(msg.twist.twist.linear)
        angular = _vec3(msg.twist.twist.angular)
    else:
        velocity_map = np.full(3, np.nan)
        angular = np.full(3, np.nan)
    return StateEstimate(stamp_ns, T, velocity_map, angular, covariance)


def path_from_msg(msg: Msg, stamp_ns: int) -> StampedPath:
    """Convert a nav_msgs/Path.

    Args:
        msg: the Path message.
        stamp_ns: the stamp chosen for it, ns.

    Returns:
        The path, each point with its own header stamp.

    Raises:
        UnusableMessageError: `nan` if any pose is not finite.
    """
    poses = tuple(
        (stamp_ns_of(p.header.stamp), pose3_from_msg(p.pose.position, p.pose.orientation))
        for p in msg.poses
    )
    return StampedPath(stamp_ns, str(msg.header.frame_id), poses)


def transforms_from_tf(msg: Msg, is_static: bool) -> list[TransformRecord]:
    """Convert a tf2_msgs/TFMessage (or ROS1 tf/tfMessage); non-finite transforms drop.

    Args:
        msg: the tf message.
        is_static: mark the records as static (read from /tf_static).

    Returns:
        One record per finite transform, each with its own header stamp.
    """
    records = []
    for transform in msg.transforms:
        try:
            pose = pose3_from_msg(transform.transform.translation, transform.transform.rotation)
        except UnusableMessageError:
            continue
        records.append(
            TransformRecord(
                stamp_ns_of(transform.header.stamp),
                str(transform.header.frame_id),
                str(transform.child_frame_id),
                pose,
                is_static,
            )
        )
    return records


def official_corners_from_apriltag_msg(
    corners_msg_px: FloatArray, corner_offset_px: float = APRILTAG_MSG_CORNER_OFFSET_PX
) -> FloatArray:
    """Return apriltag_msgs corners in berth's convention (official order, OpenCV pixels).

    The one place (with its inverse below) that owns apriltag_msgs' corner order and
    pixel offset; DESIGN.md, "Pixels".

    Args:
        corners_msg_px: (4, 2) corners as the message carries them (BL, BR, TR, TL).
        corner_offset_px: the detector's pixel-centre offset, subtracted (0.5 for
            AprilRobotics-based detectors, 0 for detectors in OpenCV's convention).

    Returns:
        (4, 2) corners TL, TR, BR, BL, OpenCV pixels.
    """
    return apriltag3_to_official(np.asarray(corners_msg_px, dtype=float).reshape(4, 2),
                                 corner_offset_px)


def apriltag_msg_corners_from_official(
    corners_px: FloatArray, corner_offset_px: float = APRILTAG_MSG_CORNER_OFFSET_PX
) -> FloatArray:
    """Return berth corners as apriltag_msgs carries them: the inverse of the reader's map.

    Args:
        corners_px: (4, 2) corners TL, TR, BR, BL, OpenCV pixels.
        corner_offset_px: the pixel-centre offset to add (berth writes 0.5, so that its
            output reads like apriltag_ros's and back the way it was written).

    Returns:
        (4, 2) corners BL, BR, TR, TL in the detector's pixel convention.
    """
    return official_to_apriltag3(np.asarray(corners_px, dtype=float).reshape(4, 2),
                                 corner_offset_px)


def detections_from_apriltag(
    msg: Msg, stamp_ns: int, corner_offset_px: float = APRILTAG_MSG_CORNER_OFFSET_PX
) -> TagDetections:
    """Convert apriltag_msgs/ApriltagArrayStamped to corner detections in berth's convention.

    Corners are reordered to the official order and shifted by `corner_offset_px` (see
    `official_corners_from_apriltag_msg`). A tag with a non-finite corner is dropped.

    Args:
        msg: the ApriltagArrayStamped message.
        stamp_ns: the stamp chosen for it, ns.
        corner_offset_px: the publishing detector's pixel-centre offset, px.

    Returns:
        One TagCornerDetection per tag: corners (4, 2) px, official order, OpenCV pixels.
    """
    corners = []
    for tag in msg.apriltags:
        corners_msg_px = np.array([[p.x, p.y] for p in tag.corners], dtype=float)
        if corners_msg_px.shape != (4, 2) or not np.all(np.isfinite(corners_msg_px)):
            continue
        corners.append(
            TagCornerDetection(
                tag_id=int(tag.id),
                corners_px=official_corners_from_apriltag_msg(corners_msg_px, corner_offset_px),
                family=str(tag.family),
                hamming=int(tag.hamming),
            )
        )
    return TagDetections(stamp_ns, corners=tuple(corners), frame_id=str(msg.header.frame_id))


def alvar_stamp_and_frame(msg: Msg) -> tuple[int, str]:
    """Return the (stamp ns, frame id) of an AlvarMarkers message.

    ar_track_alvar before 0.7 leaves the array header empty and stamps only the markers,
    so an empty array header falls back to the first marker's header.

    Args:
        msg: the AlvarMarkers message.

    Returns:
        (stamp ns, frame id); (0, "") when neither the array nor a marker has them.
    """
    stamp_ns = stamp_ns_of(msg.header.stamp)
    frame_id = str(msg.header.frame_id)
    if msg.markers:
        first = msg.markers[0]
        if stamp_ns == 0:
            stamp_ns = stamp_ns_of(first.header.stamp) or stamp_ns_of(first.pose.header.stamp)
        if not frame_id:
            frame_id = str(first.header.frame_id) or str(first.pose.header.frame_id)
    return stamp_ns, frame_id


def detections_from_alvar(msg: Msg, stamp_ns: int, frame_id: str) -> TagDetections:
    """Convert ar_track_alvar_msgs/AlvarMarkers to pose detections (T_cam_tag per marker).

    A marker with a non-finite pose is dropped.

    Args:
        msg: the AlvarMarkers message.
        stamp_ns: the stamp chosen for it, ns.
        frame_id: the camera frame (see `alvar_stamp_and_frame`).

    Returns:
        One TagPoseDetection per marker: T_cam_tag and the tracker's confidence.
    """
    poses = []
    for marker in msg.markers:
        try:
            T_cam_tag = pose3_from_msg(marker.pose.pose.position, marker.pose.pose.orientation)
        except UnusableMessageError:
            continue
        poses.append(TagPoseDetection(int(marker.id), T_cam_tag, float(marker.confidence)))
    return TagDetections(stamp_ns, poses=tuple(poses), frame_id=frame_id)

