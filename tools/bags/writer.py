"""Write berth records to ROS1 bags or ROS2 mcap/sqlite3, atomically.

The output appears under its final name only when the writer closes without error: the
bag is written into a hidden sibling directory, renamed into place on success and removed
on failure. The format follows the path: `.bag` is ROS1 (Noetic types), `.mcap` a single
ROS2 mcap file (Humble types, CDR), anything else a ROS2 bag directory with mcap storage;
`bag_format=BagFormat.SQLITE3` writes a ROS2 directory with sqlite3 storage instead.
Messages are built by `tools.bags.build.MessageBuilder`; the staging, the rosbags writer
and the serialization are `tools.bags.staged.StagedBag`'s.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy.typing as npt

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
from tools.bags.msgdefs import ALVAR_MARKERS, APRILTAG_ARRAY, BagFormat
from tools.bags.staged import StagedBag, bag_format_for

__all__ = ["BagWriter", "Transform", "bag_format_for"]


class BagWriter(StagedBag):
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
        super().__init__(path, bag_format=bag_format, overwrite=overwrite)
        self._build = MessageBuilder(self._typestore)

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
