"""Build ROS messages from berth records for one typestore (pure: no files, no clocks).

`BagWriter` serializes what these return. ROS1 and ROS2 differ only in details handled
here: ROS1 headers carry `seq`, ROS1 CameraInfo spells `K`/`D` where ROS2 has `k`/`d`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from rosbags.typesys.store import Typestore

from tags.frames import pose3_to_tq
from tags.types import (
    CameraInfo,
    FloatArray,
    GpsFix,
    ImuSample,
    Pose3,
    StateEstimate,
    TagDetections,
    TagPoseDetection,
)
from tools.bags.convert import apriltag_msg_corners_from_official, covariance_ros_from_gtsam
from tools.bags.msgdefs import ALVAR_MARKERS, APRILTAG_ARRAY

__all__ = ["MessageBuilder", "Transform"]

Transform = tuple[str, str, Pose3]
"""(parent frame, child frame, T_parent_child)."""

Msg = Any
"""A message instance of the builder's typestore."""

_MAX_SEC = 2**31 - 1

# Raw layouts BagWriter.write_image accepts: (ndim, dtype) -> ROS encoding.
_RAW_LAYOUTS = {(2, "uint8"): "mono8", (2, "uint16"): "mono16", (3, "uint8"): "bgr8"}


def _bits_of(family: str) -> int:
    """Return the data bits per side of an AprilTag family name (tag36h11 -> 6, else 0)."""
    digits = "".join(ch for ch in family.removeprefix("tag").split("h")[0] if ch.isdigit())
    return round(float(digits) ** 0.5) if digits else 0


class MessageBuilder:
    """Make messages of one typestore; keeps the per-topic ROS1 header `seq` counters."""

    def __init__(self, typestore: Typestore) -> None:
        """Bind to a typestore (from `tools.bags.msgdefs.writer_typestore`)."""
        self.typestore = typestore
        header_fields = typestore.fielddefs["std_msgs/msg/Header"][1]
        self._header_has_seq = any(name == "seq" for name, _ in header_fields)
        camera_fields = typestore.fielddefs["sensor_msgs/msg/CameraInfo"][1]
        self._lower_case_matrices = any(name == "k" for name, _ in camera_fields)
        self._seq: dict[str, int] = {}

    # -- pieces ------------------------------------------------------------------------

    def msg(self, msgtype: str, **fields: Any) -> Msg:
        """Instantiate `msgtype` with the given fields."""
        return self.typestore.types[msgtype](**fields)

    def time(self, stamp_ns: int) -> Msg:
        """Return a builtin_interfaces/Time.

        Raises:
            ValueError: a negative stamp, or one past 2038-01-19 (ROS2 `sec` is an int32,
                and rosbags writes ROS1 time the same way).
        """
        if stamp_ns < 0:
            raise ValueError(f"negative stamp {stamp_ns} ns")
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        if sec > _MAX_SEC:
            raise ValueError(f"stamp {stamp_ns} ns is past the last ROS time (2038-01-19)")
        return self.msg("builtin_interfaces/msg/Time", sec=sec, nanosec=nanosec)

    def header(self, topic: str, stamp_ns: int, frame_id: str) -> Msg:
        """Return a std_msgs/Header (with a per-topic `seq` in ROS1)."""
        if not self._header_has_seq:
            return self.msg("std_msgs/msg/Header", stamp=self.time(stamp_ns), frame_id=frame_id)
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        return self.msg(
            "std_msgs/msg/Header", seq=seq, stamp=self.time(stamp_ns), frame_id=frame_id
        )

    def vector3(self, v: FloatArray, msgtype: str = "geometry_msgs/msg/Vector3") -> Msg:
        """Return a Vector3 (or Point, via `msgtype`)."""
        x, y, z = (float(c) for c in np.asarray(v, dtype=float).reshape(3))
        return self.msg(msgtype, x=x, y=y, z=z)

    def quaternion(self, q_xyzw: FloatArray) -> Msg:
        """Return a geometry_msgs/Quaternion from (qx, qy, qz, qw)."""
        x, y, z, w = (float(c) for c in q_xyzw)
        return self.msg("geometry_msgs/msg/Quaternion", x=x, y=y, z=z, w=w)

    def pose(self, pose: Pose3) -> Msg:
        """Return a geometry_msgs/Pose."""
        t, q = pose3_to_tq(pose)
        return self.msg(
            "geometry_msgs/msg/Pose",
            position=self.vector3(t, "geometry_msgs/msg/Point"),
            orientation=self.quaternion(q),
        )

    def pose_stamped(self, topic: str, stamp_ns: int, pose: Pose3, frame_id: str) -> Msg:
        """Return a geometry_msgs/PoseStamped."""
        return self.msg(
            "geometry_msgs/msg/PoseStamped",
            header=self.header(topic, stamp_ns, frame_id),
            pose=self.pose(pose),
        )

    def pose_with_covariance(self, estimate: StateEstimate) -> Msg:
        """Return a geometry_msgs/PoseWithCovariance, covariance in ROS order."""
        covariance = covariance_ros_from_gtsam(estimate.covariance, estimate.T_map_base)
        return self.msg(
            "geometry_msgs/msg/PoseWithCovariance",
            pose=self.pose(estimate.T_map_base),
            covariance=covariance.reshape(36).astype(np.float64),
        )

    # -- whole messages ----------------------------------------------------------------

    def tf_message(self, topic: str, stamp_ns: int, transforms: Sequence[Transform]) -> Msg:
        """Return a tf2_msgs/TFMessage, every transform stamped `stamp_ns`."""
        stamped = []
        for parent, child, T_parent_child in transforms:
            t, q = pose3_to_tq(T_parent_child)
            stamped.append(
                self.msg(
                    "geometry_msgs/msg/TransformStamped",
                    header=self.header(topic, stamp_ns, parent),
                    child_frame_id=child,
                    transform=self.msg(
                        "geometry_msgs/msg/Transform",
                        translation=self.vector3(t),
                        rotation=self.quaternion(q),
                    ),
                )
            )
        return self.msg("tf2_msgs/msg/TFMessage", transforms=stamped)

    def compressed_image(
        self, topic: str, stamp_ns: int, data: bytes, frame_id: str, image_format: str
    ) -> Msg:
        """Return a sensor_msgs/CompressedImage."""
        return self.msg(
            "sensor_msgs/msg/CompressedImage",
            header=self.header(topic, stamp_ns, frame_id),
            format=image_format,
            data=np.frombuffer(data, dtype=np.uint8).copy(),
        )

    def image(self, topic: str, stamp_ns: int, pixels: npt.NDArray[Any], frame_id: str) -> Msg:
        """Return a raw sensor_msgs/Image: mono8, mono16 (little-endian) or bgr8.

        Raises:
            ValueError: an empty image or a layout other than HxW uint8/uint16, HxWx3 uint8.
        """
        array = np.ascontiguousarray(pixels)
        encoding = _RAW_LAYOUTS.get((array.ndim, str(array.dtype)))
        if encoding is None or array.size == 0 or (array.ndim == 3 and array.shape[2] != 3):
            raise ValueError(
                f"a {array.dtype} image of shape {array.shape} is not mono8, mono16 or bgr8"
            )
        height, width = array.shape[:2]
        data = array.astype(array.dtype.newbyteorder("<"), copy=False).tobytes()
        return self.msg(
            "sensor_msgs/msg/Image",
            header=self.header(topic, stamp_ns, frame_id),
            height=height,
            width=width,
            encoding=encoding,
            is_bigendian=0,
            step=len(data) // height,
            data=np.frombuffer(data, dtype=np.uint8).copy(),
        )

    def camera_info(self, topic: str, stamp_ns: int, info: CameraInfo) -> Msg:
        """Return a sensor_msgs/CameraInfo: R = identity, P = [K | 0], no binning or ROI."""
        K = np.asarray(info.K, dtype=float).reshape(3, 3)
        P = np.hstack([K, np.zeros((3, 1))])
        matrices: dict[str, Any] = {
            "D": np.asarray(info.D, dtype=float).reshape(-1).copy(),
            "K": K.reshape(9).copy(),
            "R": np.eye(3).reshape(9),
            "P": P.reshape(12),
        }
        if self._lower_case_matrices:  # ROS2 spells them k, d, r, p
            matrices = {name.lower(): value for name, value in matrices.items()}
        roi = self.msg(
            "sensor_msgs/msg/RegionOfInterest",
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False,
        )
        return self.msg(
            "sensor_msgs/msg/CameraInfo",
            header=self.header(topic, stamp_ns, info.frame_id),
            height=int(info.height),
            width=int(info.width),
            distortion_model=info.distortion_model,
            binning_x=0,
            binning_y=0,
            roi=roi,
            **matrices,
        )

    def imu(self, topic: str, sample: ImuSample, frame_id: str) -> Msg:
        """Return a sensor_msgs/Imu without orientation (orientation_covariance[0] = -1)."""
        no_orientation = np.zeros(9)
        no_orientation[0] = -1.0
        return self.msg(
            "sensor_msgs/msg/Imu",
            header=self.header(topic, sample.stamp_ns, frame_id),
            orientation=self.quaternion(np.array([0.0, 0.0, 0.0, 1.0])),
            orientation_covariance=no_orientation,
            angular_velocity=self.vector3(sample.gyro_radps),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=self.vector3(sample.accel_mps2),
            linear_acceleration_covariance=np.zeros(9),
        )

    def navsatfix(self, topic: str, fix: GpsFix, frame_id: str) -> Msg:
        """Return a sensor_msgs/NavSatFix; a covariance with NaN is written as unknown."""
        covariance = np.asarray(fix.position_covariance_m2, dtype=float).reshape(9)
        known = bool(np.all(np.isfinite(covariance)))
        return self.msg(
            "sensor_msgs/msg/NavSatFix",
            header=self.header(topic, fix.stamp_ns, frame_id),
            # STATUS_FIX, SERVICE_GPS
            status=self.msg("sensor_msgs/msg/NavSatStatus", status=0, service=1),
            latitude=float(fix.latitude_deg),
            longitude=float(fix.longitude_deg),
            altitude=float(fix.altitude_m),
            position_covariance=covariance.copy() if known else np.zeros(9),
            # COVARIANCE_TYPE_KNOWN or COVARIANCE_TYPE_UNKNOWN
            position_covariance_type=3 if known else 0,
        )

    def alvar_markers(
        self, topic: str, stamp_ns: int, detections: Sequence[TagPoseDetection], frame_id: str
    ) -> Msg:
        """Return an ar_track_alvar_msgs/AlvarMarkers; confidence rounded, NaN -> 0."""
        markers = []
        for detection in detections:
            confidence = detection.confidence
            markers.append(
                self.msg(
                    "ar_track_alvar_msgs/msg/AlvarMarker",
                    header=self.header(topic, stamp_ns, frame_id),
                    id=int(detection.tag_id),
                    confidence=0 if np.isnan(confidence) else round(confidence),
                    pose=self.pose_stamped(topic, stamp_ns, detection.T_cam_tag, frame_id),
                )
            )
        return self.msg(
            ALVAR_MARKERS, header=self.header(topic, stamp_ns, frame_id), markers=markers
        )

    def apriltag_array(self, topic: str, detections: TagDetections) -> Msg:
        """Return an apriltag_msgs/ApriltagArrayStamped in apriltag_ros's convention.

        Corners go from berth's (official order, OpenCV pixels) to the message's (BL, BR,
        TR, TL, +0.5 px) through `convert.apriltag_msg_corners_from_official`, so the
        reader's `detections_from_apriltag` gives back what was written; the centre is
        their mean.
        """
        point = "geometry_msgs/msg/Point"
        tags = []
        for tag in detections.corners:
            corners = apriltag_msg_corners_from_official(tag.corners_px)
            centre = corners.mean(axis=0)
            tags.append(
                self.msg(
                    "apriltag_msgs/msg/Apriltag",
                    id=int(tag.tag_id),
                    family=tag.family,
                    hamming=int(tag.hamming),
                    border=1,
                    bits=_bits_of(tag.family),
                    center=self.msg(point, x=float(centre[0]), y=float(centre[1]), z=0.0),
                    corners=[self.msg(point, x=float(u), y=float(v), z=0.0) for u, v in corners],
                )
            )
        return self.msg(
            APRILTAG_ARRAY,
            header=self.header(topic, detections.stamp_ns, detections.frame_id),
            apriltags=tags,
        )

    def pose_with_covariance_stamped(
        self, topic: str, estimate: StateEstimate, frame_id: str
    ) -> Msg:
        """Return a geometry_msgs/PoseWithCovarianceStamped of T_map_base."""
        return self.msg(
            "geometry_msgs/msg/PoseWithCovarianceStamped",
            header=self.header(topic, estimate.stamp_ns, frame_id),
            pose=self.pose_with_covariance(estimate),
        )

    def odometry(
        self, topic: str, estimate: StateEstimate, frame_id: str, child_frame_id: str
    ) -> Msg:
        """Return a nav_msgs/Odometry, twist rotated into the child (base_link) frame."""
        R = np.asarray(estimate.T_map_base.rotation().matrix())
        # v_base = R_map_base^T v_map: REP-105 odometry twist is in the child frame.
        velocity_base = R.T @ np.asarray(estimate.velocity_map_mps, dtype=float)
        twist = self.msg(
            "geometry_msgs/msg/Twist",
            linear=self.vector3(velocity_base),
            angular=self.vector3(estimate.angular_velocity_base_radps),
        )
        return self.msg(
            "nav_msgs/msg/Odometry",
            header=self.header(topic, estimate.stamp_ns, frame_id),
            child_frame_id=child_frame_id,
            pose=self.pose_with_covariance(estimate),
            twist=self.msg(
                "geometry_msgs/msg/TwistWithCovariance", twist=twist, covariance=np.zeros(36)
            ),
        )

    def path(
        self, topic: str, stamp_ns: int, poses: Sequence[tuple[int, Pose3]], frame_id: str
    ) -> Msg:
        """Return a nav_msgs/Path of (stamp_ns, pose) points."""
        return self.msg(
            "nav_msgs/msg/Path",
            header=self.header(topic, stamp_ns, frame_id),
            poses=[self.pose_stamped(topic, t, pose, frame_id) for t, pose in poses],
        )
