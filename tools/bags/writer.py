"""Write berth records to ROS1 bags or ROS2 mcap, atomically.

The output appears under its final name only when the writer closes without error: the
bag is written into a hidden sibling directory, renamed into place on success and removed
on failure. The format follows the path: `.bag` is ROS1 (Noetic types), `.mcap` a single
ROS2 mcap file (Humble types, CDR), anything else a ROS2 bag directory with mcap storage;
`bag_format=BagFormat.SQLITE3` writes a ROS2 directory with sqlite3 storage instead.
"""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Sequence
from contextlib import suppress
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt
from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag1 import Writer as Rosbag1Writer
from rosbags.rosbag1 import WriterError as Rosbag1WriterError
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Rosbag2Writer
from rosbags.rosbag2 import WriterError as Rosbag2WriterError
from rosbags.serde import SerdeError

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
from tools.bags.convert import covariance_ros_from_gtsam
from tools.bags.msgdefs import ALVAR_MARKERS, APRILTAG_ARRAY, BagFormat, writer_typestore
from tools.errors import BagError

__all__ = ["BagWriter", "bag_format_for"]

Transform = tuple[str, str, Pose3]
"""(parent frame, child frame, T_parent_child)."""

# What tf2's static broadcaster offers, so `ros2 bag play` republishes /tf_static latched.
_LATCHED_QOS = Qos(
    QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
    QosTime(0, 0), QosTime(0, 0), QosLiveliness.AUTOMATIC, QosTime(0, 0), False,
)

_WRITE_ERRORS = (Rosbag1WriterError, Rosbag2WriterError, SerdeError, OSError, ValueError)


def bag_format_for(path: str | Path) -> BagFormat:
    """Return the format a path's suffix asks for: .bag ROS1, .mcap mcap, else a ROS2 dir."""
    suffix = Path(path).suffix
    if suffix == ".bag":
        return BagFormat.ROS1
    if suffix == ".mcap":
        return BagFormat.MCAP
    return BagFormat.ROS2_DIR


def _sec_nanosec(stamp_ns: int) -> tuple[int, int]:
    if stamp_ns < 0:
        raise BagError(f"negative stamp {stamp_ns} ns cannot be written")
    return divmod(int(stamp_ns), 1_000_000_000)


def _bits_of(family: str) -> int:
    """Return the data bits per side of an AprilTag family name (tag36h11 -> 6)."""
    digits = "".join(ch for ch in family.removeprefix("tag").split("h")[0] if ch.isdigit())
    return round(float(digits) ** 0.5) if digits else 0


class BagWriter:
    """Write typed berth records to a bag (context manager, atomic).

    Usage:
        with BagWriter(out_dir / "run.mcap") as bag:
            bag.write_imu("/imu/data", sample, "imu_link")

    The bag time of a message is its stamp, unless a sensor writer is given
    `bag_time_ns`: when the recorder received it, later than the stamp by the transport
    latency (what a real recording looks like, and what `BagSource` reorders).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        bag_format: BagFormat | None = None,
        overwrite: bool = False,
    ) -> None:
        """Prepare to write `path` (nothing touches the disk until `open`/`with`).

        Args:
            path: the output: `x.bag`, `x.mcap`, or a ROS2 bag directory.
            bag_format: force a format instead of following the suffix.
            overwrite: replace an existing output on success (else refuse).

        Raises:
            BagError: the output exists and `overwrite` is False.
        """
        self.path = Path(path)
        self.bag_format = bag_format or bag_format_for(self.path)
        self.overwrite = overwrite
        if self.path.exists() and not overwrite:
            raise BagError(f"{self.path}: exists already (pass overwrite=True to replace it)")
        self._typestore = writer_typestore(self.bag_format)
        self._is_ros1 = self.bag_format is BagFormat.ROS1
        self._staging: Path | None = None
        self._writer: Rosbag1Writer | Rosbag2Writer | None = None
        self._connections: dict[tuple[str, str], Connection] = {}
        self._header_has_seq = any(
            name == "seq" for name, _ in self._typestore.fielddefs["std_msgs/msg/Header"][1]
        )
        self._seq: dict[str, int] = {}

    # -- lifecycle ---------------------------------------------------------------------

    def open(self) -> None:
        """Create the staging directory and open the underlying rosbags writer.

        Raises:
            BagError: the parent directory is missing or not writable.
        """
        parent = self.path.parent
        staging = parent / f".{self.path.name}.partial-{uuid.uuid4().hex[:8]}"
        try:
            staging.mkdir()
        except OSError as err:
            raise BagError(f"{self.path}: cannot create a file here ({err})") from err
        self._staging = staging
        # The inner name is the final stem, so a ROS2 directory's mcap file is `stem.mcap`.
        inner = staging / (self.path.name if self._is_ros1 else self.path.stem)
        writer: Rosbag1Writer | Rosbag2Writer
        if self._is_ros1:
            writer = Rosbag1Writer(inner)
        else:
            plugin = (
                StoragePlugin.SQLITE3
                if self.bag_format is BagFormat.SQLITE3
                else StoragePlugin.MCAP
            )
            writer = Rosbag2Writer(inner, version=9, storage_plugin=plugin)
        try:
            writer.open()
        except _WRITE_ERRORS as err:
            self._discard()
            raise BagError(f"{self.path}: cannot open for writing ({err})") from err
        self._writer = writer

    def close(self) -> None:
        """Finish the bag and move it to its final name.

        Raises:
            BagError: the bag cannot be finished or moved (the partial output is removed).
        """
        writer, staging = self._writer, self._staging
        if writer is None or staging is None:
            raise BagError(f"{self.path}: writer is not open")
        self._writer = None
        try:
            writer.close()
            inner = staging / (self.path.name if self._is_ros1 else self.path.stem)
            if self.bag_format is BagFormat.MCAP:
                # A lone .mcap carries its schemas; rosbags reads it without metadata.yaml.
                produced = inner / f"{self.path.stem}.mcap"
            else:
                produced = inner
            if self.path.exists() and self.overwrite:
                if self.path.is_dir():
                    shutil.rmtree(self.path)
                else:
                    self.path.unlink()
            os.replace(produced, self.path)
        except _WRITE_ERRORS as err:
            self._discard()
            raise BagError(f"{self.path}: cannot finish the bag ({err})") from err
        self._discard()

    def abort(self) -> None:
        """Drop everything written so far; the final path is left untouched."""
        writer, self._writer = self._writer, None
        if writer is not None:
            # The staging directory goes regardless, so a failing abort changes nothing.
            with suppress(Exception):
                writer.abort()
        self._discard()

    def _discard(self) -> None:
        staging, self._staging = self._staging, None
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)

    def __enter__(self) -> BagWriter:
        """Open the bag."""
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        """Close on success; on an exception discard the partial bag and re-raise."""
        if exc_type is None:
            self.close()
        else:
            self.abort()

    # -- plumbing ----------------------------------------------------------------------

    def _msg(self, msgtype: str, **fields: Any) -> Any:
        return self._typestore.types[msgtype](**fields)

    def _write(
        self, topic: str, msgtype: str, stamp_ns: int, msg: Any, bag_time_ns: int | None = None
    ) -> None:
        writer = self._writer
        if writer is None:
            raise BagError(f"{self.path}: writer is not open (use it as a context manager)")
        key = (topic, msgtype)
        try:
            connection = self._connections.get(key)
            if connection is None:
                if isinstance(writer, Rosbag1Writer):
                    latching = 1 if topic.endswith("tf_static") else None
                    connection = writer.add_connection(
                        topic, msgtype, typestore=self._typestore, latching=latching
                    )
                else:
                    qos = [_LATCHED_QOS] if topic.endswith("tf_static") else []
                    connection = writer.add_connection(
                        topic, msgtype, typestore=self._typestore, offered_qos_profiles=qos
                    )
                self._connections[key] = connection
            if self._is_ros1:
                data = self._typestore.serialize_ros1(msg, msgtype)
            else:
                data = self._typestore.serialize_cdr(msg, msgtype)
            writer.write(connection, int(stamp_ns if bag_time_ns is None else bag_time_ns), data)
        except _WRITE_ERRORS as err:
            raise BagError(
                f"{self.path}: cannot write {msgtype} on {topic} at {stamp_ns * 1e-9:.9f} s "
                f"({err})"
            ) from err

    def _time(self, stamp_ns: int) -> Any:
        sec, nanosec = _sec_nanosec(stamp_ns)
        return self._msg("builtin_interfaces/msg/Time", sec=sec, nanosec=nanosec)

    def _header(self, topic: str, stamp_ns: int, frame_id: str) -> Any:
        if self._header_has_seq:
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            return self._msg(
                "std_msgs/msg/Header", seq=seq, stamp=self._time(stamp_ns), frame_id=frame_id
            )
        return self._msg("std_msgs/msg/Header", stamp=self._time(stamp_ns), frame_id=frame_id)

    def _vector3(self, v: FloatArray, msgtype: str = "geometry_msgs/msg/Vector3") -> Any:
        x, y, z = (float(c) for c in np.asarray(v, dtype=float).reshape(3))
        return self._msg(msgtype, x=x, y=y, z=z)

    def _quaternion(self, q_xyzw: FloatArray) -> Any:
        x, y, z, w = (float(c) for c in q_xyzw)
        return self._msg("geometry_msgs/msg/Quaternion", x=x, y=y, z=z, w=w)

    def _pose(self, pose: Pose3) -> Any:
        t, q = pose3_to_tq(pose)
        return self._msg(
            "geometry_msgs/msg/Pose",
            position=self._vector3(t, "geometry_msgs/msg/Point"),
            orientation=self._quaternion(q),
        )

    def _pose_stamped(self, topic: str, stamp_ns: int, pose: Pose3, frame_id: str) -> Any:
        return self._msg(
            "geometry_msgs/msg/PoseStamped",
            header=self._header(topic, stamp_ns, frame_id),
            pose=self._pose(pose),
        )

    def _pose_with_covariance(self, estimate: StateEstimate) -> Any:
        covariance = covariance_ros_from_gtsam(estimate.covariance, estimate.T_map_base)
        return self._msg(
            "geometry_msgs/msg/PoseWithCovariance",
            pose=self._pose(estimate.T_map_base),
            covariance=covariance.reshape(36).astype(np.float64),
        )

    def _tf_message(self, topic: str, stamp_ns: int, transforms: Sequence[Transform]) -> Any:
        stamped = []
        for parent, child, T_parent_child in transforms:
            t, q = pose3_to_tq(T_parent_child)
            stamped.append(
                self._msg(
                    "geometry_msgs/msg/TransformStamped",
                    header=self._header(topic, stamp_ns, parent),
                    child_frame_id=child,
                    transform=self._msg(
                        "geometry_msgs/msg/Transform",
                        translation=self._vector3(t),
                        rotation=self._quaternion(q),
                    ),
                )
            )
        return self._msg("tf2_msgs/msg/TFMessage", transforms=stamped)

    # -- sensor streams ----------------------------------------------------------------

    def write_image_compressed(
        self, topic: str, stamp_ns: int, jpeg_bytes: bytes, frame_id: str,
        image_format: str = "jpeg", *, bag_time_ns: int | None = None,
    ) -> None:
        """Write a sensor_msgs/CompressedImage.

        Args:
            topic: e.g. `/csi_cam_0/image_raw/compressed`.
            stamp_ns: exposure time, ns.
            jpeg_bytes: the encoded image (JPEG, or PNG with image_format="png").
            frame_id: the camera optical frame.
            image_format: the message's `format` field.

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        msg = self._msg(
            "sensor_msgs/msg/CompressedImage",
            header=self._header(topic, stamp_ns, frame_id),
            format=image_format,
            data=np.frombuffer(jpeg_bytes, dtype=np.uint8).copy(),
        )
        self._write(topic, "sensor_msgs/msg/CompressedImage", stamp_ns, msg, bag_time_ns)

    def write_image(
        self, topic: str, stamp_ns: int, pixels: npt.NDArray[Any], frame_id: str, *,
        bag_time_ns: int | None = None,
    ) -> None:
        """Write a raw sensor_msgs/Image: mono8 (HxW uint8), mono16 (HxW uint16), bgr8.

        Args:
            topic: e.g. `/csi_cam_0/image_raw`.
            stamp_ns: exposure time, ns.
            pixels: HxW uint8/uint16 or HxWx3 uint8 BGR.
            frame_id: the camera optical frame.

        Raises:
            BagError: an unsupported pixel layout, or the message cannot be written.
        """
        array = np.ascontiguousarray(pixels)
        layouts = {(2, "uint8"): "mono8", (2, "uint16"): "mono16", (3, "uint8"): "bgr8"}
        encoding = layouts.get((array.ndim, str(array.dtype)))
        if encoding is None or array.size == 0 or (array.ndim == 3 and array.shape[2] != 3):
            raise BagError(
                f"{self.path}: cannot write a {array.dtype} image of shape {array.shape} on "
                f"{topic} (mono8, mono16 or bgr8)"
            )
        height, width = array.shape[:2]
        data = array.astype(array.dtype.newbyteorder("<"), copy=False).tobytes()
        msg = self._msg(
            "sensor_msgs/msg/Image",
            header=self._header(topic, stamp_ns, frame_id),
            height=height,
            width=width,
            encoding=encoding,
            is_bigendian=0,
            step=len(data) // height,
            data=np.frombuffer(data, dtype=np.uint8).copy(),
        )
        self._write(topic, "sensor_msgs/msg/Image", stamp_ns, msg, bag_time_ns)

    def write_camera_info(
        self, topic: str, stamp_ns: int, info: CameraInfo, *, bag_time_ns: int | None = None
    ) -> None:
        """Write a sensor_msgs/CameraInfo (R = identity, P = [K | 0], no binning or ROI).

        Args:
            topic: e.g. `/csi_cam_0/camera_info`.
            stamp_ns: ns.
            info: the intrinsics; its frame_id becomes the header frame.

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        K = np.asarray(info.K, dtype=float).reshape(3, 3)
        P = np.hstack([K, np.zeros((3, 1))])
        fields: dict[str, Any] = {
            "D": np.asarray(info.D, dtype=float).reshape(-1).copy(),
            "K": K.reshape(9).copy(),
            "R": np.eye(3).reshape(9),
            "P": P.reshape(12),
        }
        if not self._is_ros1:
            fields = {name.lower(): value for name, value in fields.items()}
        roi = self._msg(
            "sensor_msgs/msg/RegionOfInterest",
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False,
        )
        msg = self._msg(
            "sensor_msgs/msg/CameraInfo",
            header=self._header(topic, stamp_ns, info.frame_id),
            height=int(info.height),
            width=int(info.width),
            distortion_model=info.distortion_model,
            binning_x=0,
            binning_y=0,
            roi=roi,
            **fields,
        )
        self._write(topic, "sensor_msgs/msg/CameraInfo", stamp_ns, msg, bag_time_ns)

    def write_imu(
        self, topic: str, sample: ImuSample, frame_id: str, *, bag_time_ns: int | None = None
    ) -> None:
        """Write a sensor_msgs/Imu with no orientation (orientation_covariance[0] = -1).

        Args:
            topic: e.g. `/imu/data`.
            sample: accelerations and rates; its stamp is the message stamp.
            frame_id: the IMU frame.

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        no_orientation = np.zeros(9)
        no_orientation[0] = -1.0
        msg = self._msg(
            "sensor_msgs/msg/Imu",
            header=self._header(topic, sample.stamp_ns, frame_id),
            orientation=self._quaternion(np.array([0.0, 0.0, 0.0, 1.0])),
            orientation_covariance=no_orientation,
            angular_velocity=self._vector3(sample.gyro_radps),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=self._vector3(sample.accel_mps2),
            linear_acceleration_covariance=np.zeros(9),
        )
        self._write(topic, "sensor_msgs/msg/Imu", sample.stamp_ns, msg, bag_time_ns)

    def write_navsatfix(
        self, topic: str, fix: GpsFix, frame_id: str, *, bag_time_ns: int | None = None
    ) -> None:
        """Write a sensor_msgs/NavSatFix (status FIX, GPS service).

        A covariance with any NaN is written as unknown (type 0, zeros); otherwise as
        COVARIANCE_TYPE_KNOWN (3).

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        covariance = np.asarray(fix.position_covariance_m2, dtype=float).reshape(9)
        known = bool(np.all(np.isfinite(covariance)))
        msg = self._msg(
            "sensor_msgs/msg/NavSatFix",
            header=self._header(topic, fix.stamp_ns, frame_id),
            status=self._msg("sensor_msgs/msg/NavSatStatus", status=0, service=1),
            latitude=float(fix.latitude_deg),
            longitude=float(fix.longitude_deg),
            altitude=float(fix.altitude_m),
            position_covariance=covariance.copy() if known else np.zeros(9),
            position_covariance_type=3 if known else 0,
        )
        self._write(topic, "sensor_msgs/msg/NavSatFix", fix.stamp_ns, msg, bag_time_ns)

    def write_pose_stamped(
        self, topic: str, stamp_ns: int, pose: Pose3, frame_id: str, *,
        bag_time_ns: int | None = None,
    ) -> None:
        """Write a geometry_msgs/PoseStamped (drone truth: T_map_base with frame_id `map`).

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        msg = self._pose_stamped(topic, stamp_ns, pose, frame_id)
        self._write(topic, "geometry_msgs/msg/PoseStamped", stamp_ns, msg, bag_time_ns)

    def write_tf_static(
        self, transforms: Sequence[Transform], stamp_ns: int = 0, topic: str = "/tf_static"
    ) -> None:
        """Write one latched tf2_msgs/TFMessage of static transforms.

        Args:
            transforms: (parent, child, T_parent_child) triples.
            stamp_ns: header stamp and bag time, ns; 0 (the default) sorts first and
                reads back at bag time 0.
            topic: the static tf topic.

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        msg = self._tf_message(topic, stamp_ns, transforms)
        self._write(topic, "tf2_msgs/msg/TFMessage", stamp_ns, msg)

    def write_tf(
        self, stamp_ns: int, transforms: Sequence[Transform], topic: str = "/tf"
    ) -> None:
        """Write one tf2_msgs/TFMessage of transforms sharing a stamp.

        Args:
            stamp_ns: header stamp of every transform, ns.
            transforms: (parent, child, T_parent_child) triples.
            topic: the tf topic.

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        msg = self._tf_message(topic, stamp_ns, transforms)
        self._write(topic, "tf2_msgs/msg/TFMessage", stamp_ns, msg)

    # -- detections --------------------------------------------------------------------

    def write_alvar_markers(
        self, topic: str, stamp_ns: int, detections: Sequence[TagPoseDetection], frame_id: str,
        *, bag_time_ns: int | None = None,
    ) -> None:
        """Write an ar_track_alvar_msgs/AlvarMarkers (array, markers and poses all stamped).

        Confidence is a uint32 in the message: it is rounded, and NaN is written as 0.

        Args:
            topic: e.g. `/ar_pose_marker`.
            stamp_ns: the image stamp, ns.
            detections: T_cam_tag per marker.
            frame_id: the camera frame.

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        markers = []
        for detection in detections:
            confidence = detection.confidence
            markers.append(
                self._msg(
                    "ar_track_alvar_msgs/msg/AlvarMarker",
                    header=self._header(topic, stamp_ns, frame_id),
                    id=int(detection.tag_id),
                    confidence=0 if np.isnan(confidence) else round(confidence),
                    pose=self._pose_stamped(topic, stamp_ns, detection.T_cam_tag, frame_id),
                )
            )
        msg = self._msg(
            ALVAR_MARKERS, header=self._header(topic, stamp_ns, frame_id), markers=markers
        )
        self._write(topic, ALVAR_MARKERS, stamp_ns, msg, bag_time_ns)

    def write_apriltag_detections(
        self, topic: str, detections: TagDetections, *, bag_time_ns: int | None = None
    ) -> None:
        """Write an apriltag_msgs/ApriltagArrayStamped of corner detections.

        Corners are written as given (no +0.5 px shift, no reordering); the centre is
        their mean, `border` 1 and `bits` from the family name (tag36h11 -> 6).

        Args:
            topic: e.g. `/detector/tags`.
            detections: the frame's corner detections; stamp and frame_id from it.

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        point = "geometry_msgs/msg/Point"
        tags = []
        for tag in detections.corners:
            corners = np.asarray(tag.corners_px, dtype=float).reshape(4, 2)
            centre = corners.mean(axis=0)
            tags.append(
                self._msg(
                    "apriltag_msgs/msg/Apriltag",
                    id=int(tag.tag_id),
                    family=tag.family,
                    hamming=int(tag.hamming),
                    border=1,
                    bits=_bits_of(tag.family),
                    center=self._msg(point, x=float(centre[0]), y=float(centre[1]), z=0.0),
                    corners=[
                        self._msg(point, x=float(u), y=float(v), z=0.0) for u, v in corners
                    ],
                )
            )
        msg = self._msg(
            APRILTAG_ARRAY,
            header=self._header(topic, detections.stamp_ns, detections.frame_id),
            apriltags=tags,
        )
        self._write(topic, APRILTAG_ARRAY, detections.stamp_ns, msg, bag_time_ns)

    # -- replay outputs ----------------------------------------------------------------

    def write_pose_with_covariance(
        self, topic: str, estimate: StateEstimate, frame_id: str = "map"
    ) -> None:
        """Write a geometry_msgs/PoseWithCovarianceStamped of T_map_base.

        The covariance is converted from gtsam's body-tangent order (rotation first) to
        ROS's parent-frame (x, y, z, rx, ry, rz); NaN becomes zeros (unknown).

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        msg = self._msg(
            "geometry_msgs/msg/PoseWithCovarianceStamped",
            header=self._header(topic, estimate.stamp_ns, frame_id),
            pose=self._pose_with_covariance(estimate),
        )
        self._write(topic, "geometry_msgs/msg/PoseWithCovarianceStamped", estimate.stamp_ns, msg)

    def write_odometry(
        self, topic: str, estimate: StateEstimate, frame_id: str = "map",
        child_frame_id: str = "base_link",
    ) -> None:
        """Write a nav_msgs/Odometry: pose in `frame_id`, twist in `child_frame_id`.

        The map-frame velocity is rotated into base_link, as REP-105 odometry expects;
        twist covariance is unknown (zeros). NaN velocities are written as NaN.

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        R = np.asarray(estimate.T_map_base.rotation().matrix())
        velocity_base = R.T @ np.asarray(estimate.velocity_map_mps, dtype=float)
        twist = self._msg(
            "geometry_msgs/msg/Twist",
            linear=self._vector3(velocity_base),
            angular=self._vector3(estimate.angular_velocity_base_radps),
        )
        msg = self._msg(
            "nav_msgs/msg/Odometry",
            header=self._header(topic, estimate.stamp_ns, frame_id),
            child_frame_id=child_frame_id,
            pose=self._pose_with_covariance(estimate),
            twist=self._msg(
                "geometry_msgs/msg/TwistWithCovariance", twist=twist, covariance=np.zeros(36)
            ),
        )
        self._write(topic, "nav_msgs/msg/Odometry", estimate.stamp_ns, msg)

    def write_path(
        self, topic: str, stamp_ns: int, poses: Sequence[tuple[int, Pose3]],
        frame_id: str = "map",
    ) -> None:
        """Write a nav_msgs/Path.

        Args:
            topic: e.g. `/berth/path`.
            stamp_ns: the path's header stamp, ns.
            poses: (stamp_ns, T_map_base) per point.
            frame_id: the frame of the poses.

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        msg = self._msg(
            "nav_msgs/msg/Path",
            header=self._header(topic, stamp_ns, frame_id),
            poses=[self._pose_stamped(topic, t, pose, frame_id) for t, pose in poses],
        )
        self._write(topic, "nav_msgs/msg/Path", stamp_ns, msg)
