"""Load a trajectory to score from a TUM file or a bag topic.

Bags are read with `tools.bags.BagSource`. A topic's message type decides how it is read:
geometry_msgs/PoseStamped (drone truth), nav_msgs/Odometry or
geometry_msgs/PoseWithCovarianceStamped (estimates), or tf2_msgs/TFMessage (the transform
`parent -> child`, by default map -> base_link). Without a topic, the bag must hold exactly
one pose-carrying topic (else the error lists them); a bag with only tf uses the frames.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from slam.trajectory import Trajectory, read_tum
from tags.types import Pose3, StateEstimate, TruthPose
from tools.errors import BagError

__all__ = ["BAG_SUFFIXES", "POSE_TYPES", "TF_TYPES", "is_bag", "load_trajectory"]

BAG_SUFFIXES = (".bag", ".mcap", ".db3")
"""File suffixes read as bags (a directory with metadata.yaml is a ROS2 bag too)."""

POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry",
              "geometry_msgs/msg/PoseWithCovarianceStamped")
"""Message types whose pose is a trajectory sample."""

TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
"""Message types read as a parent -> child transform stream."""


def is_bag(path: str | Path) -> bool:
    """Return True if `path` names a bag (by suffix, or a ROS2 bag directory)."""
    p = Path(path)
    return p.suffix.lower() in BAG_SUFFIXES or (p.is_dir() and (p / "metadata.yaml").exists())


def load_trajectory(path: str | Path, *, topic: str | None = None,
                    tf_frames: tuple[str, str] = ("map", "base_link")) -> Trajectory:
    """Read a trajectory from a TUM file or from one topic of a bag.

    Args:
        path: a TUM file, or a bag (.bag, .mcap, .db3, ROS2 directory).
        topic: the bag topic to read (default: the only pose topic).
        tf_frames: (parent, child) frames when the topic is tf.

    Returns:
        The trajectory, stamps increasing (repeated stamps keep the first pose).

    Raises:
        TrajectoryError: a TUM file is malformed.
        BagError: the bag is unreadable, the topic is missing or ambiguous, or it holds no
            poses.
    """
    p = Path(path)
    if not is_bag(p):
        if topic is not None:
            raise BagError(f"{p}: not a bag (.bag, .mcap, .db3), so it has no topic {topic}")
        return read_tum(p)
    from tools.bags import BagSource, TopicKind, inventory

    types = inventory(p).topic_types()
    if topic is None:
        candidates = sorted(t for t, kind in types.items() if kind in POSE_TYPES)
        if len(candidates) > 1:
            raise BagError(f"{p}: several pose topics ({', '.join(candidates)}); "
                           "choose one with --estimate-topic / --truth-topic")
        if candidates:
            topic = candidates[0]
        elif any(kind in TF_TYPES for kind in types.values()):
            topic = next(t for t, kind in sorted(types.items())
                         if kind in TF_TYPES and not t.endswith("tf_static"))
        else:
            raise BagError(f"{p}: no PoseStamped, Odometry, PoseWithCovarianceStamped or tf "
                           f"topic (has: {', '.join(sorted(types)) or 'nothing'})")
    if topic not in types:
        raise BagError(f"{p}: no topic {topic} (has: {', '.join(sorted(types))})")
    msgtype = types[topic]
    samples: list[tuple[int, Pose3]] = []
    if msgtype in TF_TYPES:
        parent, child = tf_frames
        source = BagSource(p, topics={TopicKind.TF: topic}, kinds=(TopicKind.TF,))
        for item in source.records():
            record = item.record
            if (getattr(record, "parent_frame", None) == parent
                    and getattr(record, "child_frame", None) == child):
                # The transform's own header stamp; the message's may be the bag time.
                stamp_ns = int(getattr(record, "stamp_ns", 0)) or item.stamp_ns
                samples.append((stamp_ns, record.T_parent_child))  # type: ignore[union-attr]
        what = f"{topic} ({parent} -> {child})"
    elif msgtype == "geometry_msgs/msg/PoseStamped":
        source = BagSource(p, topics={TopicKind.TRUTH: topic}, kinds=(TopicKind.TRUTH,))
        samples = [(item.stamp_ns, item.record.T_map_base) for item in source.records()
                   if isinstance(item.record, TruthPose)]
        what = topic
    elif msgtype in POSE_TYPES:
        source = BagSource(p, topics={TopicKind.ESTIMATE: topic}, kinds=(TopicKind.ESTIMATE,))
        samples = [(item.stamp_ns, item.record.T_map_base) for item in source.records()
                   if isinstance(item.record, StateEstimate)]
        what = topic
    else:
        raise BagError(f"{p}: {topic} is {msgtype}, not a pose (PoseStamped, Odometry, "
                       "PoseWithCovarianceStamped or TFMessage)")
    if not samples:
        raise BagError(f"{p}: no poses on {what}")
    return _trajectory_from_samples(samples)


def _trajectory_from_samples(samples: Iterable[tuple[int, Pose3]]) -> Trajectory:
    ordered = sorted(samples, key=lambda s: s[0])
    stamps: list[int] = []
    poses: list[Pose3] = []
    for stamp_ns, pose in ordered:
        if stamps and stamp_ns <= stamps[-1]:
            continue
        stamps.append(int(stamp_ns))
        poses.append(pose)
    return Trajectory.from_poses(np.asarray(stamps, dtype=np.int64), poses)
