"""Read recorded runs (ROS1 .bag, ROS2 sqlite3 or mcap) as time-ordered berth records.

Message definitions come from the bags themselves (rosbags `AnyReader`), so Melodic-era
types such as ar_track_alvar_msgs/AlvarMarkers or apriltag_msgs read without ROS.

Timestamps (`StampSource.AUTO`, the default): a record is stamped with its header stamp
when that is non-zero and within `max_clock_skew_s` of the time the bag recorded it,
else with the bag time (counted as `bag_time:<topic>`: drivers that stamp with a boot
clock or leave stamps at zero). Records come out in stamp order: a reorder buffer holds
them for `max_clock_skew_s` of bag time, which is enough because every accepted header
stamp is within that skew of its bag time. Within a topic a stamp that does not increase
is skipped (`out_of_order:<topic>`), as is a record older than one already yielded
(`late:<topic>`, only possible with `StampSource.HEADER`); unusable messages are skipped
with their reason (`nan`, `no_data`, `no_fix`, `undecodable` for raw images).
`BagSource.stats` holds every count, and the first of each kind is logged as a warning.
Compressed images stay encoded: `decode_image` decodes them when the consumer wants them.
A ROS1 bag whose index is missing or unreadable (cut off by a power loss, or `rosbag
record`'s *.bag.active), or an MCAP file cut off mid-chunk, is read up to its last
complete message from a repaired temporary copy (`tools.bags.repair`), with one warning
that says how much was recovered. So is a ROS1 bag whose index disagrees with its chunks
(a flipped byte: `tools.bags.index_check`), whose scan must then recover every message;
a whole bag whose scan stops short is refused with one line.
"""

from __future__ import annotations

import heapq
import logging
from collections import Counter
from collections.abc import Callable, Collection, Iterator, Mapping
from contextlib import ExitStack
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection

from tags.camera_yaml import validate_camera_info
from tags.types import CameraInfo
from tools.bags import convert
from tools.bags.errors import ImageDecodeError
from tools.bags.inventory import (
    READ_ERRORS,
    BagInventory,
    BagPaths,
    TopicSummary,
    as_paths,
    inventory,
    one_line,
    open_bag,
)
from tools.bags.records import BagRecord, Record, TopicKind
from tools.bags.topics import DEFAULT_KINDS, IMAGE_COMPRESSED, resolve_topics
from tools.errors import BagError

__all__ = [
    "BagInventory",
    "BagPaths",
    "BagSource",
    "StampSource",
    "TopicSummary",
    "inventory",
]

_LOG = logging.getLogger(__name__)

# This many IMU samples in a row unusable (NaN, absurd or stamped backwards) is a broken
# IMU, not a glitch: refuse the bag rather than estimate without it and score it as fine.
# A single bad sample is skipped and counted. Well inside the reorder buffer, so the
# error comes before any frame that would have used those samples.
IMU_MAX_BAD_IN_ROW = 5
# The skips that count toward it; their warning waits until the run of bad samples ends,
# so that a refused bag says one line, not a warning and then the error.
_IMU_GUARDED = frozenset({"nan", "absurd", "out_of_order"})


class StampSource(Enum):
    """Which clock orders the records."""

    AUTO = "auto"
    """Header stamp when non-zero and near bag time, else bag time."""
    HEADER = "header"
    """Header stamp whenever the message has a non-zero one."""
    BAG = "bag"
    """The time the recorder received the message."""


@dataclass(frozen=True)
class _Selected:
    kind: TopicKind
    topic: str
    msgtype: str


class BagSource:
    """Yield berth records from one or several bags in timestamp order.

    Usage:
        source = BagSource("run.bag", topics={"image": "/cam/image/compressed"})
        for item in source:          # BagRecord(stamp_ns, kind, topic, frame_id, record)
            ...
        source.stats                 # {"read:/imu/data": 3061, "nan:/imu/data": 2, ...}

    Topics are found by message type (see tools.bags.topics for the rules); the bags
    are opened once here to check them, and again for each pass over the records.
    Values are passed on as recorded, except apriltag corners, which come out in berth's
    convention (official order, OpenCV pixels: see `convert.detections_from_apriltag`);
    IMU orientation is kept when the driver publishes one.
    """

    def __init__(
        self,
        paths: BagPaths,
        *,
        topics: Mapping[TopicKind | str, str] | None = None,
        kinds: Collection[TopicKind] | None = None,
        required: Collection[TopicKind] = (),
        stamp_source: StampSource = StampSource.AUTO,
        max_clock_skew_s: float = 2.0,
        stamp_skew_warn_s: float | None = None,
        apriltag_corner_offset_px: float = convert.APRILTAG_MSG_CORNER_OFFSET_PX,
    ) -> None:
        """Open the bags, check them and choose the topics.

        Args:
            paths: bag file(s) (.bag, .mcap, .db3) or ROS2 bag directory(ies); several
                are merged by time.
            topics: explicit topic per kind, e.g. {"imu": "/mavros/imu/data"}.
            kinds: the kinds to read (default: the sensor kinds, `DEFAULT_KINDS`;
                `estimate` and `path`, the replay outputs, only when asked).
            required: kinds that must be present.
            stamp_source: which clock orders the records (see the module docstring).
            max_clock_skew_s: largest accepted |header - bag time|, s; also the length
                of the reorder buffer.
            stamp_skew_warn_s: count (`stamp_skew:<topic>`, warned once) each message
                whose non-zero header stamp is further than this from its bag time, s;
                None counts nothing.
            apriltag_corner_offset_px: pixel-centre offset of the detector that published
                apriltag_msgs corners (0.5 for AprilRobotics-based ones and berth's own
                output, 0 for detectors in OpenCV's convention).

        Raises:
            BagError: a bag is missing or unreadable, an override names a missing topic,
                a kind is ambiguous, or a required kind is absent (listing the topics).
        """
        self.paths = as_paths(paths)
        if not self.paths:
            raise BagError("no bag paths given")
        self.stamp_source = stamp_source
        self.max_clock_skew_ns = int(max_clock_skew_s * 1e9)
        self.apriltag_corner_offset_px = apriltag_corner_offset_px
        self.stamp_skew_warn_ns = (None if stamp_skew_warn_s is None
                                   else int(stamp_skew_warn_s * 1e9))
        self.inventory = inventory(self.paths)
        where = ", ".join(str(p) for p in self.paths)
        self.topics: dict[TopicKind, tuple[str, ...]] = resolve_topics(
            self.inventory.topic_types(),
            DEFAULT_KINDS if kinds is None else kinds,
            topics,
            required,
            where=where,
        )
        types = self.inventory.topic_types()
        self._selected = {
            topic: _Selected(kind, topic, types[topic])
            for kind, chosen in self.topics.items()
            for topic in chosen
        }
        self._stats: Counter[str] = Counter()
        self._imu_bad_in_row: Counter[str] = Counter()
        self._imu_bad_reason: dict[str, str] = {}
        self._imu_warned: set[str] = set()

    @property
    def stats(self) -> dict[str, int]:
        """Return the counts of the last pass: `read:`, skips and fallbacks, per topic."""
        return dict(self._stats)

    def topic(self, kind: TopicKind) -> str | None:
        """Return the (first) topic chosen for a kind, or None if the bags have none."""
        chosen = self.topics.get(kind, ())
        return chosen[0] if chosen else None

    def first_camera_info(self) -> CameraInfo | None:
        """Return the first CameraInfo of the chosen camera_info topic, or None.

        Reads only that topic; `stats` of the last full pass are kept.
        """
        saved = self._stats
        try:
            for item in self.records(only=(TopicKind.CAMERA_INFO,)):
                if isinstance(item.record, CameraInfo):
                    where = f"{', '.join(str(p) for p in self.paths)}:{item.topic}"
                    return validate_camera_info(item.record, where)
            return None
        finally:
            self._stats = saved

    def __iter__(self) -> Iterator[BagRecord]:
        """Iterate over all chosen records (same as `records()`)."""
        return self.records()

    def _count(self, reason: str, topic: str, warn: bool = True) -> None:
        key = f"{reason}:{topic}"
        if warn and self._stats[key] == 0 and reason not in {"read", "yielded"}:
            _LOG.warning("%s: first %s message (counted in stats[%r])", topic, reason, key)
        self._stats[key] += 1

    def _imu_guarded(self, reason: str, topic: str) -> bool:
        """Return whether `_check_imu` watches this skip (its warning waits for the run)."""
        return reason in _IMU_GUARDED and self._selected[topic].kind is TopicKind.IMU

    def _imu_recovered(self, topic: str) -> None:
        """A usable IMU sample ended a run of bad ones: warn now for the first of a kind."""
        bad = self._imu_bad_in_row.pop(topic, 0)
        reason = self._imu_bad_reason.pop(topic, "")
        if bad and reason not in self._imu_warned:
            self._imu_warned.add(reason)
            _LOG.warning("%s: first %s message (counted in stats[%r])", topic, reason,
                         f"{reason}:{topic}")

    def _check_imu(self, path: Path, topic: str, bag_ns: int, reason: str,
                   detail: str) -> None:
        """Raise when an IMU topic has had `IMU_MAX_BAD_IN_ROW` unusable samples in a row.

        Raises:
            BagError: naming the file, topic, bag time, reason and the last bad value.
        """
        if self._selected[topic].kind is not TopicKind.IMU or reason == "no_data":
            return
        self._imu_bad_in_row[topic] += 1
        self._imu_bad_reason.setdefault(topic, reason)
        if self._imu_bad_in_row[topic] >= IMU_MAX_BAD_IN_ROW:
            what = {"out_of_order": "stamps not increasing (non-monotonic IMU)",
                    "nan": "non-finite values", "absurd": "absurd values",
                    "no_data": "no data (covariance -1)"}.get(reason, reason)
            raise BagError(f"{path}: {topic} at bag time {bag_ns * 1e-9:.9f} s: "
                           f"{IMU_MAX_BAD_IN_ROW} IMU samples in a row unusable, {what}: "
                           f"{detail}")

    def _choose_stamp(self, header_ns: int, bag_ns: int, topic: str, quiet: bool = False) -> int:
        if (self.stamp_skew_warn_ns is not None and header_ns > 0 and not quiet
                and abs(header_ns - bag_ns) > self.stamp_skew_warn_ns):
            key = f"stamp_skew:{topic}"
            if self._stats[key] == 0:
                _LOG.warning("%s: header stamp %.3f s and bag time %.3f s differ by %.1f s; "
                             "ordering by %s time (counted in stats[%r])", topic,
                             header_ns * 1e-9, bag_ns * 1e-9, (header_ns - bag_ns) * 1e-9,
                             self.stamp_source.value, key)
            self._stats[key] += 1
        # Static transforms are often stamped 0 on purpose: that fallback is not news.
        if self.stamp_source is StampSource.BAG or header_ns <= 0:
            if self.stamp_source is not StampSource.BAG and not quiet:
                self._count("bag_time", topic)
            return bag_ns
        if self.stamp_source is StampSource.AUTO and (
            abs(header_ns - bag_ns) > self.max_clock_skew_ns
        ):
            self._count("bag_time", topic)
            return bag_ns
        return header_ns

    def _convert(self, selected: _Selected, msg: Any, bag_ns: int) -> list[BagRecord]:
        """Convert one deserialized message into zero or more records."""
        kind, topic, msgtype = selected.kind, selected.topic, selected.msgtype
        if kind is TopicKind.TF:
            is_static = topic.endswith("tf_static")
            return [
                BagRecord(
                    self._choose_stamp(t.stamp_ns, bag_ns, topic, quiet=is_static),
                    kind, topic, t.parent_frame, t,
                )
                for t in convert.transforms_from_tf(msg, is_static)
            ]
        if kind is TopicKind.TAGS and msgtype.endswith("/AlvarMarkers"):
            header_ns, frame_id = convert.alvar_stamp_and_frame(msg)
        else:
            header_ns = convert.stamp_ns_of(msg.header.stamp)
            frame_id = str(msg.header.frame_id)
        stamp_ns = self._choose_stamp(header_ns, bag_ns, topic)
        record: Record
        if kind is TopicKind.IMAGE:
            record = convert.image_from_msg(msg, stamp_ns, msgtype == IMAGE_COMPRESSED)
        elif kind is TopicKind.CAMERA_INFO:
            record = convert.camera_info_from_msg(msg)
        elif kind is TopicKind.IMU:
            record = convert.imu_from_msg(msg, stamp_ns)
        elif kind is TopicKind.GPS:
            record = convert.gps_from_navsatfix(msg, stamp_ns)
        elif kind is TopicKind.TRUTH:
            record = convert.truth_from_msg(msg, msgtype, stamp_ns)
        elif kind is TopicKind.TAGS and msgtype.endswith("/AlvarMarkers"):
            record = convert.detections_from_alvar(msg, stamp_ns, frame_id)
        elif kind is TopicKind.TAGS:
            record = convert.detections_from_apriltag(msg, stamp_ns,
                                                      self.apriltag_corner_offset_px)
        elif kind is TopicKind.ODOMETRY:
            record = convert.odometry_from_msg(msg, stamp_ns)
        elif kind is TopicKind.ESTIMATE:
            record = convert.estimate_from_msg(msg, msgtype, stamp_ns)
        else:
            record = convert.path_from_msg(msg, stamp_ns)
        return [BagRecord(stamp_ns, kind, topic, frame_id, record)]

    def _raw_messages(
        self, stack: ExitStack, topics: Collection[str]
    ) -> Iterator[tuple[int, int, Path, Connection, bytes, Callable[[bytes, str], object]]]:
        """Merge the chosen connections of every bag by bag time."""
        streams = []
        for index, path in enumerate(self.paths):
            reader = stack.enter_context(open_bag(path))
            connections = [c for c in reader.connections if c.topic in topics]
            if connections:
                streams.append(_tagged(reader, connections, index, path))
        return heapq.merge(*streams, key=lambda item: (item[0], item[1]))

    def records(self, only: Collection[TopicKind] | None = None) -> Iterator[BagRecord]:
        """Yield the records of the chosen topics in stamp order, resetting `stats`.

        Args:
            only: restrict this pass to some of the chosen kinds.

        Yields:
            BagRecord(stamp_ns, kind, topic, frame_id, record).

        Raises:
            BagError: a message cannot be read or deserialized (one line naming the file,
                topic and bag time).
        """
        self._stats = Counter()
        self._imu_bad_in_row = Counter()
        self._imu_bad_reason = {}
        self._imu_warned = set()
        topics = {
            topic for topic, sel in self._selected.items() if only is None or sel.kind in only
        }
        window_ns = 0 if self.stamp_source is StampSource.BAG else self.max_clock_skew_ns
        pending: list[tuple[int, int, BagRecord]] = []
        last_per_topic: dict[str, int] = {}
        last_out = -(2**63)
        sequence = 0
        with ExitStack() as stack:
            raw = self._raw_messages(stack, topics)
            while True:
                item = next(raw, None)
                if item is None:
                    break
                bag_ns, _, path, connection, data, deserialize = item
                topic = connection.topic
                self._count("read", topic)
                try:
                    msg = deserialize(data, connection.msgtype)
                    converted = self._convert(self._selected[topic], msg, bag_ns)
                except convert.UnusableMessageError as skip:
                    self._count(skip.reason, topic, warn=not self._imu_guarded(skip.reason,
                                                                              topic))
                    self._check_imu(path, topic, bag_ns, skip.reason, skip.detail)
                    converted = []
                except ImageDecodeError:
                    # A raw image with an unknown encoding or short data: skip like a
                    # corrupt JPEG, which the consumer meets in decode_image.
                    self._count("undecodable", topic)
                    converted = []
                except BagError:
                    raise
                except READ_ERRORS as err:
                    raise BagError(
                        f"{path}: cannot read {topic} at bag time {bag_ns * 1e-9:.9f} s "
                        f"({one_line(err)})"
                    ) from err
                for record in converted:
                    if record.kind is not TopicKind.TF:
                        previous_ns = last_per_topic.get(topic, -(2**63))
                        if record.stamp_ns <= previous_ns:
                            self._count("out_of_order", topic,
                                        warn=not self._imu_guarded("out_of_order", topic))
                            self._check_imu(path, topic, bag_ns, "out_of_order",
                                            f"stamp {record.stamp_ns * 1e-9:.9f} s after "
                                            f"{previous_ns * 1e-9:.9f} s")
                            continue
                        last_per_topic[topic] = record.stamp_ns
                        self._imu_recovered(topic)
                    if record.stamp_ns < last_out:
                        self._count("late", topic)
                        continue
                    heapq.heappush(pending, (record.stamp_ns, sequence, record))
                    sequence += 1
                while pending and pending[0][0] <= bag_ns - window_ns:
                    last_out = pending[0][0]
                    out = heapq.heappop(pending)[2]
                    self._count("yielded", out.topic)
                    yield out
            while pending:
                out = heapq.heappop(pending)[2]
                self._count("yielded", out.topic)
                yield out


def _tagged(
    reader: AnyReader, connections: list[Connection], index: int, path: Path
) -> Iterator[tuple[int, int, Path, Connection, bytes, Callable[[bytes, str], object]]]:
    """Tag one bag's messages with its index, path and deserializer for the merge.

    Raises:
        BagError: the bag breaks off or holds a corrupt chunk (names the file and the last
            bag time read).
    """
    last_ns: int | None = None
    try:
        for connection, bag_ns, data in reader.messages(connections=connections):
            last_ns = bag_ns
            yield bag_ns, index, path, connection, data, reader.deserialize
    except READ_ERRORS as err:
        after = "at the start" if last_ns is None else f"after bag time {last_ns * 1e-9:.9f} s"
        raise BagError(f"{path}: cannot read {after} ({one_line(err)})") from err
