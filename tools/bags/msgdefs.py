"""Message definitions that the stock rosbags typestores lack, and the typestores berth writes.

Reading never needs these: ROS1 bags and ROS2 mcap files embed their definitions, and
`AnyReader` builds its typestore from them. Writing does: rosbags ships no
`ar_track_alvar_msgs` or `apriltag_msgs`, and its ROS1 Noetic store has no
`tf2_msgs/TFMessage` (tf2_msgs is not in the Noetic store it generates from).
"""

from __future__ import annotations

from enum import Enum

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

__all__ = ["ALVAR_MARKERS", "APRILTAG_ARRAY", "BagFormat", "writer_typestore"]

# ar_track_alvar_msgs as released for Kinetic..Noetic (ros-perception/ar_track_alvar,
# ar_track_alvar_msgs/msg/). Its ROS1 md5sums are AlvarMarker ef2b6ad42bcb18e16b22fefb5c0fb85f
# and AlvarMarkers 943fe17bfb0b4ea7890368d0b25ad0ad, the values rosbag records from a real
# node. Later forks add `string str` to AlvarMarker; bags carrying that variant still read,
# since reading takes the definition from the bag.
_ALVAR_MARKER_MSG = """\
Header header
uint32 id
uint32 confidence
geometry_msgs/PoseStamped pose
"""
_ALVAR_MARKERS_MSG = """\
Header header
AlvarMarker[] markers
"""

# apriltag_msgs as embedded in the tagslam_test bags (berndpfrommer/tagslam_test): the
# ROS1 md5sum of ApriltagArrayStamped is 179c9ccf1becf89d2541dd94fbd5accd.
_APRILTAG_MSG = """\
int32 id
string family
int32 hamming
int32 border
int32 bits
geometry_msgs/Point center
geometry_msgs/Point[4] corners
"""
_APRILTAG_ARRAY_MSG = """\
std_msgs/Header header
Apriltag[] apriltags
"""

_TF_MESSAGE_MSG = "geometry_msgs/TransformStamped[] transforms\n"

ALVAR_MARKERS = "ar_track_alvar_msgs/msg/AlvarMarkers"
"""The ar_track_alvar marker array type, in rosbags' normalised `pkg/msg/Type` form."""
APRILTAG_ARRAY = "apriltag_msgs/msg/ApriltagArrayStamped"
"""The apriltag_msgs detection array type (tagslam_test bags)."""


class BagFormat(Enum):
    """The on-disk formats `BagWriter` produces."""

    ROS1 = "ros1"
    """A ROS1 `.bag` file (Noetic message definitions)."""
    MCAP = "mcap"
    """A single ROS2 `.mcap` file (Humble definitions, CDR)."""
    ROS2_DIR = "ros2_dir"
    """A ROS2 bag directory: `metadata.yaml` plus one mcap file."""
    SQLITE3 = "sqlite3"
    """A ROS2 bag directory with sqlite3 storage (`metadata.yaml` plus one .db3)."""


def writer_typestore(bag_format: BagFormat) -> Typestore:
    """Return a typestore for writing `bag_format`, with berth's extra types registered.

    Args:
        bag_format: the format being written; ROS1 gets Noetic, the others Humble.

    Returns:
        A fresh typestore holding the stock types plus AlvarMarker(s), Apriltag(ArrayStamped)
        and, for ROS1, tf2_msgs/TFMessage.
    """
    store = Stores.ROS1_NOETIC if bag_format is BagFormat.ROS1 else Stores.ROS2_HUMBLE
    typestore = get_typestore(store)
    extra = {}
    extra.update(get_types_from_msg(_ALVAR_MARKER_MSG, "ar_track_alvar_msgs/msg/AlvarMarker"))
    extra.update(get_types_from_msg(_ALVAR_MARKERS_MSG, ALVAR_MARKERS))
    extra.update(get_types_from_msg(_APRILTAG_MSG, "apriltag_msgs/msg/Apriltag"))
    extra.update(get_types_from_msg(_APRILTAG_ARRAY_MSG, APRILTAG_ARRAY))
    if "tf2_msgs/msg/TFMessage" not in typestore.types:
        extra.update(get_types_from_msg(_TF_MESSAGE_MSG, "tf2_msgs/msg/TFMessage"))
    typestore.register(extra)
    return typestore
