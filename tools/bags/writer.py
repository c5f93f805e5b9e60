"""Write berth records to ROS1 bags or ROS2 mcap/sqlite3, atomically.

The output appears under its final name only when the writer closes without error: the
bag is written into a hidden sibling directory, renamed into place on success and removed
on failure. The format follows the path: `.bag` is ROS1 (Noetic types), `.mcap` a single
ROS2 mcap file (Humble types, CDR), anything else a ROS2 bag directory with mcap storage;
`bag_format=BagFormat.SQLITE3` writes a ROS2 directory with sqlite3 storage instead.
Messages are built by `tools.bags.build.MessageBuilder`.
"""

from __future__ import annotations

import os
import shutil
import struct
import uuid
from collections.abc import Callable, Sequence
from contextlib import suppress
from pathlib import Path
from types import TracebackType
from typing import Any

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

from tags.types import (
    CameraInfo,
    GpsFix,
    ImuSample,
    Pose3,
    StateEstimate,
    TagDetections,
    TagPoseDetection,
)
from tools.bags.build import MessageBuilder, Transform
from tools.bags.msgdefs import ALVAR_MARKERS, APRILTAG_ARRAY, BagFormat, writer_typestore
from tools.errors import BagError

__all__ = ["BagWriter", "Transform", "bag_format_for"]

# What tf2's static broadcaster offers, so `ros2 bag play` republishes /tf_static latched.
_LATCHED_QOS = Qos(
    QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
    QosTime(0, 0), QosTime(0, 0), QosLiveliness.AUTOMATIC, QosTime(0, 0), False,
)

# struct.error: a field value out of its wire type's range (a uint32 id of -1, say).
_WRITE_ERRORS = (
    Rosbag1WriterError, Rosbag2WriterError, SerdeError, OSError, ValueError, struct.error,
)


def bag_format_for(path: str | Path) -> BagFormat:
    """Return the format a path's suffix asks for: .bag ROS1, .mcap mcap, else a ROS2 dir."""
    suffix = Path(path).suffix
    if suffix == ".bag":
        return BagFormat.ROS1
    if suffix == ".mcap":
        return BagFormat.MCAP
    return BagFormat.ROS2_DIR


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
        self._build = MessageBuilder(self._typestore)
        self._is_ros1 = self.bag_format is BagFormat.ROS1
        self._staging: Path | None = None
        self._writer: Rosbag1Writer | Rosbag2Writer | None = None
        self._connections: dict[tuple[str, str], Connection] = {}

    # -- lifecycle ---------------------------------------------------------------------

    def _inner_path(self, staging: Path) -> Path:
        # The inner name is the final stem, so a ROS2 directory's storage file is
        # `stem.mcap` / `stem.db3` and metadata.yaml names it correctly after the rename.
        return staging / (self.path.name if self._is_ros1 else self.path.stem)

    def open(self) -> None:
        """Create the staging directory and open the underlying rosbags writer.

        Raises:
            BagError: the parent directory is missing or not writable.
        """
        staging = self.path.parent / f".{self.path.name}.partial-{uuid.uuid4().hex[:8]}"
        try:
            staging.mkdir()
        except OSError as err:
            raise BagError(f"{self.path}: cannot create a file here ({err})") from err
        self._staging = staging
        inner = self._inner_path(staging)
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
            inner = self._inner_path(staging)
            # A lone .mcap carries its schemas; rosbags reads it without metadata.yaml.
            produced = inner / f"{self.path.stem}.mcap" if (
                self.bag_format is BagFormat.MCAP
            ) else inner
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

    def _write(
        self,
        topic: str,
        msgtype: str,
        stamp_ns: int,
        build: Callable[[], Any],
        bag_time_ns: int | None = None,
    ) -> None:
        """Build, serialize and write one message, registering its connection once."""
        writer = self._writer
        if writer is None:
            raise BagError(f"{self.path}: writer is not open (use it as a context manager)")
        try:
            msg = build()
            connection = self._connections.get((topic, msgtype))
            if connection is None:
                latched = topic.endswith("tf_static")
                if isinstance(writer, Rosbag1Writer):
                    connection = writer.add_connection(
                        topic, msgtype, typestore=self._typestore, latching=1 if latched else None
                    )
                else:
                    connection = writer.add_connection(
                        topic, msgtype, typestore=self._typestore,
                        offered_qos_profiles=[_LATCHED_QOS] if latched else [],
                    )
                self._connections[(topic, msgtype)] = connection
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
            bag_time_ns: when the recorder received it, ns (default: `stamp_ns`).

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        self._write(
            topic, "sensor_msgs/msg/CompressedImage", stamp_ns,
            lambda: self._build.compressed_image(
                topic, stamp_ns, jpeg_bytes, frame_id, image_format
            ),
            bag_time_ns,
        )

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
            bag_time_ns: when the recorder received it, ns (default: `stamp_ns`).

        Raises:
            BagError: an unsupported pixel layout, or the message cannot be written.
        """
        self._write(
            topic, "sensor_msgs/msg/Image", stamp_ns,
            lambda: self._build.image(topic, stamp_ns, pixels, frame_id), bag_time_ns,
        )

    def write_camera_info(
        self, topic: str, stamp_ns: int, info: CameraInfo, *, bag_time_ns: int | None = None
    ) -> None:
        """Write a sensor_msgs/CameraInfo (R = identity, P = [K | 0], no binning or ROI).

        Args:
            topic: e.g. `/csi_cam_0/camera_info`.
            stamp_ns: ns.
            info: the intrinsics; its frame_id becomes the header frame.
            bag_time_ns: when the recorder received it, ns (default: `stamp_ns`).

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        self._write(
            topic, "sensor_msgs/msg/CameraInfo", stamp_ns,
            lambda: self._build.camera_info(topic, stamp_ns, info), bag_time_ns,
        )

    def write_imu(
        self, topic: str, sample: ImuSample, frame_id: str, *, bag_time_ns: int | None = None
    ) -> None:
        """Write a sensor_msgs/Imu with no orientation (orientation_covariance[0] = -1).

        Args:
            topic: e.g. `/imu/data`.
            sample: accelerations and rates; its stamp is the message stamp.
            frame_id: the IMU frame.
            bag_time_ns: when the recorder received it, ns (default: the sample's stamp).

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        self._write(
            topic, "sensor_msgs/msg/Imu", sample.stamp_ns,
            lambda: self._build.imu(topic, sample, frame_id), bag_time_ns,
        )

    def write_navsatfix(
        self, topic: str, fix: GpsFix, frame_id: str, *, bag_time_ns: int | None = None
    ) -> None:
        """Write a sensor_msgs/NavSatFix (status FIX, GPS service).

        A covariance with any NaN is written as unknown (type 0, zeros); otherwise as
        COVARIANCE_TYPE_KNOWN (3).

        Args:
            topic: e.g. `/mavros/global_position/raw/fix`.
            fix: the fix; its stamp is the message stamp.
            frame_id: the antenna frame.
            bag_time_ns: when the recorder received it, ns (default: the fix's stamp).

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        self._write(
            topic, "sensor_msgs/msg/NavSatFix", fix.stamp_ns,
            lambda: self._build.navsatfix(topic, fix, frame_id), bag_time_ns,
        )

    def write_pose_stamped(
        self, topic: str, stamp_ns: int, pose: Pose3, frame_id: str, *,
        bag_time_ns: int | None = None,
    ) -> None:
        """Write a geometry_msgs/PoseStamped (drone truth: T_map_base with frame_id `map`).

        Args:
            topic: e.g. `/drone/pose`.
            stamp_ns: ns.
            pose: the pose of the tracked body in `frame_id`.
            frame_id: the parent frame.
            bag_time_ns: when the recorder received it, ns (default: `stamp_ns`).

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        self._write(
            topic, "geometry_msgs/msg/PoseStamped", stamp_ns,
            lambda: self._build.pose_stamped(topic, stamp_ns, pose, frame_id), bag_time_ns,
        )

    def write_tf_static(
        self, transforms: Sequence[Transform], stamp_ns: int = 0, topic: str = "/tf_static"
    ) -> None:
        """Write one latched tf2_msgs/TFMessage of static transforms.

        Args:
            transforms: (parent, child, T_parent_child) triples.
            stamp_ns: header stamp and bag time, ns; 0 (the default) sorts first.
            topic: the static tf topic.

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        self._write(
            topic, "tf2_msgs/msg/TFMessage", stamp_ns,
            lambda: self._build.tf_message(topic, stamp_ns, transforms),
        )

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
        self._write(
            topic, "tf2_msgs/msg/TFMessage", stamp_ns,
            lambda: self._build.tf_message(topic, stamp_ns, transforms),
        )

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
            bag_time_ns: when the recorder received it, ns (default: `stamp_ns`).

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        self._write(
            topic, ALVAR_MARKERS, stamp_ns,
            lambda: self._build.alvar_markers(topic, stamp_ns, detections, frame_id),
            bag_time_ns,
        )

    def write_apriltag_detections(
        self, topic: str, detections: TagDetections, *, bag_time_ns: int | None = None
    ) -> None:
        """Write an apriltag_msgs/ApriltagArrayStamped of corner detections.

        Corners are given in berth's convention (official order, OpenCV pixels) and
        written in apriltag_ros's (BL, BR, TR, TL, +0.5 px), so that `BagSource` reads
        back what was written; the centre is their mean, `border` 1 and `bits` from the
        family name (tag36h11 -> 6).

        Args:
            topic: e.g. `/detector/tags`.
            detections: the frame's corner detections; stamp and frame_id from it.
            bag_time_ns: when the recorder received it, ns (default: the stamp).

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        self._write(
            topic, APRILTAG_ARRAY, detections.stamp_ns,
            lambda: self._build.apriltag_array(topic, detections), bag_time_ns,
        )

    # -- replay outputs ----------------------------------------------------------------

    def write_pose_with_covariance(
        self, topic: str, estimate: StateEstimate, frame_id: str = "map"
    ) -> None:
        """Write a geometry_msgs/PoseWithCovarianceStamped of T_map_base.

        The covariance is converted from gtsam's body-tangent order (rotation first) to
        ROS's parent-frame (x, y, z, rx, ry, rz); NaN becomes zeros (unknown).

        Args:
            topic: e.g. `/berth/pose`.
            estimate: the estimate; its stamp is the message stamp.
            frame_id: the frame of the pose.

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        self._write(
            topic, "geometry_msgs/msg/PoseWithCovarianceStamped", estimate.stamp_ns,
            lambda: self._build.pose_with_covariance_stamped(topic, estimate, frame_id),
        )

    def write_odometry(
        self, topic: str, estimate: StateEstimate, frame_id: str = "map",
        child_frame_id: str = "base_link",
    ) -> None:
        """Write a nav_msgs/Odometry: pose in `frame_id`, twist in `child_frame_id`.

        The map-frame velocity is rotated into base_link, as REP-105 odometry expects;
        twist covariance is unknown (zeros). NaN velocities are written as NaN.

        Args:
            topic: e.g. `/berth/odom`.
            estimate: the estimate; its stamp is the message stamp.
            frame_id: the frame of the pose.
            child_frame_id: the body frame of the twist.

        Raises:
            BagError: the writer is not open or the message cannot be written.
        """
        self._write(
            topic, "nav_msgs/msg/Odometry", estimate.stamp_ns,
            lambda: self._build.odometry(topic, estimate, frame_id, child_frame_id),
        )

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
        self._write(
            topic, "nav_msgs/msg/Path", stamp_ns,
            lambda: self._build.path(topic, stamp_ns, poses, frame_id),
        )
