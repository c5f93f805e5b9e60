"""What a set of bags holds, and opening one bag with rosbags as one-line errors.

`inventory` lists topics, types, counts and the time span (`berth info`, error messages);
`open_bag` opens one file with rosbags' AnyReader, turning every read failure into a
`BagError` naming the file, and reads a cut-off ROS1 or MCAP file, or a ROS1 bag whose
index disagrees with its chunks (`tools.bags.index_check`), from a repaired copy (see
`tools.bags.repair`).
"""

from __future__ import annotations

import errno
import os
import struct
from collections import Counter
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Rosbag1ReaderError
from rosbags.rosbag2 import ReaderError as Rosbag2ReaderError
from rosbags.serde import SerdeError
from rosbags.typesys import TypesysError

from tools.bags.index_check import header_index_pos, index_problem
from tools.bags.records import TopicKind
from tools.bags.repair import is_mcap, is_ros1, recovered_copy
from tools.bags.topics import kind_of_type
from tools.errors import BagError

__all__ = ["READ_ERRORS", "BagInventory", "BagPaths", "TopicSummary", "as_paths", "inventory",
           "one_line", "open_bag"]

BagPaths = str | Path | Sequence[str | Path]
"""One bag path (file or ROS2 directory) or several."""

# What rosbags and the libraries under it raise for files that are not bags, are cut
# short or hold garbage. rosbags guards some of its parsing with asserts, so a corrupt
# chunk can surface as AssertionError.
READ_ERRORS: tuple[type[BaseException], ...] = (
    AnyReaderError,
    Rosbag1ReaderError,
    Rosbag2ReaderError,
    SerdeError,
    TypesysError,
    OSError,
    EOFError,
    struct.error,
    ValueError,
    KeyError,
    IndexError,
    AssertionError,
    RuntimeError,
)


def as_paths(paths: BagPaths) -> list[Path]:
    """Return one path or several as a list of Paths."""
    if isinstance(paths, (str, Path)):
        return [Path(paths)]
    return [Path(p) for p in paths]


def one_line(err: BaseException) -> str:
    """Return an exception's text on one line (its type name when it has none)."""
    text = " ".join(str(err).split())
    return text or type(err).__name__


@contextmanager
def open_bag(path: Path) -> Iterator[AnyReader]:
    """Open one bag with AnyReader, turning every read failure into a one-line BagError."""
    if not path.exists():
        missing = FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), str(path))
        raise BagError(f"{path}: no such file or directory") from missing
    try:
        reader = AnyReader([path])
        reader.open()
    except READ_ERRORS as err:
        if not (is_ros1(path) or is_mcap(path)):
            raise BagError(f"{path}: not a readable bag ({one_line(err)})") from err
        # A ROS1 bag without a usable index (cut off, or `rosbag record`'s *.bag.active)
        # or an MCAP file cut off mid-chunk: read what a scan of its records recovers.
        # A file whose header points at an index inside it was written whole: a scan
        # that stops before that point lost its way at damage, it did not reach a cut.
        index_pos = header_index_pos(path) if is_ros1(path) else 0
        whole = 0 < index_pos <= path.stat().st_size
        try:
            recovered, _ = recovered_copy(path, require=(index_pos if whole else 0, 0))
        except BagError as scan_err:
            raise BagError(f"{path}: not a readable bag ({one_line(err)}); recovery "
                           f"failed: {scan_err}") from err
        reader = AnyReader([recovered])
        try:
            reader.open()
        except READ_ERRORS as reopen_err:
            raise BagError(f"{path}: not a readable bag ({one_line(err)}); the recovered "
                           f"copy is not readable either ({one_line(reopen_err)})") from err
    else:
        problem = index_problem(path, reader.readers[0]) if is_ros1(path) else None
        if problem is not None:
            # The index opened but does not describe the chunks: read what they hold.
            reader.close()
            # A scan that stops before the index, or finds fewer messages than it lists,
            # lost its way too (a record length damaged between chunks): refuse.
            recovered, _ = recovered_copy(
                path, reason=f"index disagrees with the chunks ({problem.what})",
                require=(problem.index_pos, problem.indexed_messages))
            reader = AnyReader([recovered])
            try:
                reader.open()
            except READ_ERRORS as reopen_err:
                raise BagError(f"{path}: the index disagrees with the chunks ({problem.what}) and "
                               f"the recovered copy is not readable ({one_line(reopen_err)})"
                               ) from reopen_err
    try:
        yield reader
    finally:
        reader.close()


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a bag: name, message type, message count, and the kind it reads as.

    `kind` is the kind whose discovery types include `msgtype`, None for types berth
    does not read (nav_msgs/Odometry shows as `estimate`, read only when asked for).
    """

    topic: str
    msgtype: str
    count: int
    kind: TopicKind | None = None


@dataclass(frozen=True)
class BagInventory:
    """What a set of bags holds (for `berth info` and for error messages).

    Attributes:
        paths: the bags.
        topics: one entry per topic, sorted by name (counts summed over the bags).
        start_ns, end_ns: first and last bag time, ns (0, 0 when empty).
        message_count: all messages.
    """

    paths: tuple[Path, ...]
    topics: tuple[TopicSummary, ...]
    start_ns: int
    end_ns: int
    message_count: int

    @property
    def duration_s(self) -> float:
        """Return the time between the first and last message, s."""
        return (self.end_ns - self.start_ns) * 1e-9

    def topic_types(self) -> dict[str, str]:
        """Return topic -> message type."""
        return {t.topic: t.msgtype for t in self.topics}

    def as_dict(self) -> dict[str, Any]:
        """Return a JSON-ready dict (paths as strings, times in ns and s)."""
        return {
            "paths": [str(p) for p in self.paths],
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": self.duration_s,
            "message_count": self.message_count,
            "topics": [
                {
                    "topic": t.topic,
                    "type": t.msgtype,
                    "count": t.count,
                    "kind": t.kind.value if t.kind else None,
                }
                for t in self.topics
            ],
        }

    def describe(self) -> str:
        """Return a human-readable table, one topic a line."""
        lines = [
            f"{', '.join(str(p) for p in self.paths)}: {self.message_count} messages, "
            f"{self.duration_s:.3f} s"
        ]
        width = max((len(t.topic) for t in self.topics), default=0)
        type_width = max((len(t.msgtype) for t in self.topics), default=0)
        lines += [
            f"  {t.topic:<{width}}  {t.msgtype:<{type_width}}  {t.count:>7}"
            f"  {t.kind.value if t.kind else '-'}"
            for t in self.topics
        ]
        return "\n".join(lines)


def inventory(paths: BagPaths) -> BagInventory:
    """List the topics, types, counts and time span of one or several bags.

    Args:
        paths: bag file(s) or ROS2 bag directory(ies).

    Returns:
        The inventory, counts summed per topic over the bags.

    Raises:
        BagError: a path is missing or not a readable bag (one line naming the file).
    """
    bag_paths = as_paths(paths)
    if not bag_paths:
        raise BagError("no bag paths given")
    counts: Counter[str] = Counter()
    types: dict[str, str] = {}
    starts, ends = [], []
    total = 0
    for path in bag_paths:
        with open_bag(path) as reader:
            for connection in reader.connections:
                counts[connection.topic] += connection.msgcount
                types.setdefault(connection.topic, connection.msgtype)
            if reader.message_count:
                starts.append(reader.start_time)
                # rosbags' end_time is one past the last message.
                ends.append(reader.end_time - 1)
            total += reader.message_count
    topics = tuple(
        TopicSummary(t, types[t], counts[t], kind_of_type(types[t])) for t in sorted(types)
    )
    return BagInventory(
        tuple(bag_paths), topics, min(starts, default=0), max(ends, default=0), total
    )
