"""What `BagSource` yields: each record of tags.types wrapped with its topic, kind and stamp."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple, TypeAlias

from tags.types import (
    CameraInfo,
    GpsFix,
    ImageFrame,
    ImuSample,
    OdometryMeasurement,
    Pose3,
    StateEstimate,
    TagDetections,
    TruthPose,
)

__all__ = ["BagRecord", "Record", "StampedPath", "TopicKind", "TransformRecord"]


class TopicKind(str, Enum):
    """The kinds of stream berth reads from a bag; the value is the override key."""

    IMAGE = "image"
    CAMERA_INFO = "camera_info"
    IMU = "imu"
    GPS = "gps"
    TRUTH = "truth"
    TF = "tf"
    TAGS = "tags"
    ESTIMATE = "estimate"
    PATH = "path"
    ODOMETRY = "odom"  # nav_msgs/Odometry as an input (wheel odometry, VIO)


@dataclass(frozen=True)
class TransformRecord:
    """One transform of a tf message: the pose of `child_frame` in `parent_frame`.

    Attributes:
        stamp_ns: the transform's header stamp, ns (0 is common on /tf_static).
        parent_frame: header.frame_id.
        child_frame: child_frame_id.
        T_parent_child: the transform as a `gtsam.Pose3`.
        is_static: True when read from /tf_static.
    """

    stamp_ns: int
    parent_frame: str
    child_frame: str
    T_parent_child: Pose3
    is_static: bool = False


@dataclass(frozen=True)
class StampedPath:
    """A nav_msgs/Path: stamped poses of base_link in `frame_id`.

    Attributes:
        stamp_ns: the path header stamp, ns.
        frame_id: the frame the poses are expressed in (usually `map`).
        poses: (stamp_ns, T_frame_base) per path point.
    """

    stamp_ns: int
    frame_id: str
    poses: tuple[tuple[int, Pose3], ...]


Record: TypeAlias = (
    ImageFrame
    | CameraInfo
    | ImuSample
    | GpsFix
    | TruthPose
    | TransformRecord
    | TagDetections
    | StateEstimate
    | StampedPath
    | OdometryMeasurement
)
"""Any record a bag yields."""


class BagRecord(NamedTuple):
    """One record from a bag, with where and when it came from.

    Attributes:
        stamp_ns: the time the record is ordered by, ns (see `BagSource` for the rule).
        kind: which stream it belongs to.
        topic: the bag topic.
        frame_id: the message's frame id ("" when the message has none).
        record: the typed record (ImuSample, ImageFrame, ...).
    """

    stamp_ns: int
    kind: TopicKind
    topic: str
    frame_id: str
    record: Record
