"""rosbags I/O: read recorded runs as typed berth records, write records back to bags.

Reading (`BagSource`, `inventory`) takes message definitions from the bags, so ROS1
Melodic/Noetic bags and ROS2 sqlite3/mcap bags read without ROS installed. Writing
(`BagWriter`) produces ROS1 `.bag` or ROS2 mcap, atomically. Errors are
`tools.errors.BagError` (one line naming the file); `ImageDecodeError` is one of them.
"""

from tools.bags.errors import ImageDecodeError
from tools.bags.images import decode_image
from tools.bags.msgdefs import BagFormat
from tools.bags.reader import BagInventory, BagSource, StampSource, TopicSummary, inventory
from tools.bags.records import BagRecord, StampedPath, TopicKind, TransformRecord
from tools.bags.writer import BagWriter, Transform

__all__ = [
    "BagFormat",
    "BagInventory",
    "BagRecord",
    "BagSource",
    "BagWriter",
    "ImageDecodeError",
    "StampSource",
    "StampedPath",
    "TopicKind",
    "TopicSummary",
    "Transform",
    "TransformRecord",
    "decode_image",
    "inventory",
]
