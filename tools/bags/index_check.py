"""Check a ROS1 bag's index against the chunks it points to, before trusting it.

rosbags reads a ROS1 bag through its index (the bag header's index_pos, conn_count and
chunk_count; the connection and chunk-info records at the end; the index-data records
after each chunk) and never looks at what the chunks hold unless a message is asked for.
A flipped byte there reads with no error and a wrong answer: a connection id changed in
an index-data record loses that chunk's messages of the connection, a smaller
chunk_count loses whole chunks, a changed topic in a connection record renames a topic,
a changed chunk-info time moves the bag's start. `index_problem` compares what rosbags
parsed from the index with a scan of the chunk records (every message's connection, time
and offset; every connection record) and names the first disagreement, so that the
reader can fall back to the scan that reads cut-off bags (`tools.bags.repair`).
"""

from __future__ import annotations

import contextlib
import mmap
from collections import Counter, defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.rosbag1.reader import normalize
from rosbags.typesys.msg import normalize_msgtype

from tools.bags.ros1_records import ROS1_MAGIC, _chunk_payload, _fields, _records

__all__ = ["IndexProblem", "header_index_pos", "index_problem"]

_OP_INDEX_DATA, _OP_CHUNK, _OP_CONNECTION = b"\x04", b"\x05", b"\x07"



@dataclass(frozen=True)
class IndexProblem:
    """A disagreement between the index and the chunks, and what a scan must recover.

    Attributes:
        what: one phrase naming the field and file offset that disagree.
        index_pos: where the bag header says the index starts (the chunks end there).
        indexed_messages: how many messages the index lists.
    """

    what: str
    index_pos: int
    indexed_messages: int


# One check per file version: BagSource opens a bag once per pass.
_CHECKED: dict[tuple[str, int, int], IndexProblem | None] = {}


def index_problem(path: Path, reader: Any) -> IndexProblem | None:
    """Return the first disagreement between a ROS1 bag's index and its chunks, or None.

    Args:
        path: the bag file.
        reader: the opened rosbags `rosbag1.Reader` of that file (its parsed index:
            `connections`, `chunk_infos`, `chunks`, `indexes`).

    Returns:
        The first disagreement, or None when the index describes the chunks exactly, or
        when a chunk itself is damaged (data, not index: reading it fails, naming the bag
        time, as without this check).
    """
    stat = path.stat()
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    if key not in _CHECKED:
        with path.open("rb") as stream:
            mapped = mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ)
            try:
                content = memoryview(mapped)
                what = _compare(content, reader)
                _CHECKED[key] = None if what is None else IndexProblem(
                    what, _index_pos(content),
                    sum(len(entries) for entries in reader.indexes.values()))
            finally:
                with contextlib.suppress(BufferError):
                    mapped.close()
    return _CHECKED[key]


def header_index_pos(path: Path) -> int:
    """Return where a ROS1 bag's header says its index starts (0 when unreadable)."""
    with path.open("rb") as stream:
        return _index_pos(memoryview(stream.read(8192)))


def _index_pos(content: memoryview) -> int:
    """Return the bag header's index_pos (0 when unreadable)."""
    for fields, _, _ in _records(content, len(ROS1_MAGIC)):
        return int.from_bytes(fields.get("index_pos", b"")[:8], "little")
    return 0


def _chunks(content: memoryview) -> Iterator[tuple[int, dict[str, bytes], memoryview]]:
    """Yield (file offset, header fields, data) of each top-level chunk record."""
    pos = len(ROS1_MAGIC)
    for fields, data, end in _records(content, pos):
        if end < 0:
            return
        if fields.get("op", b"")[:1] == _OP_CHUNK:
            yield pos, fields, data
        pos = end


def _compare(content: memoryview, reader: Any) -> str | None:
    # What the chunks hold: per connection (time, chunk offset, offset in chunk) of
    # every message record, and the connection records written inside the chunks.
    held: dict[int, list[tuple[int, int, int]]] = defaultdict(list)
    defined: dict[int, tuple[str, str, str, str]] = {}
    per_chunk: dict[int, tuple[Counter[int], int, int]] = {}
    # A recorder may index a message at the connection record written just before it
    # (rosbags' reader skips such records): map those offsets to the message's.
    alias: dict[tuple[int, int], int] = {}
    for chunk_pos, fields, data in _chunks(content):
        payload = _chunk_payload(fields.get("compression", b"none"), data, complete=True)
        if data and not payload:
            return None  # a compressed chunk that does not decompress: data damage
        counts: Counter[int] = Counter()
        first_ns, last_ns = 2**63 - 1, 0
        offset = 0
        preceding: list[int] = []
        for inner, inner_data, end in _records(payload):
            if end < 0:
                return None  # damage inside the chunk: the reader meets it at its bag time
            op = inner.get("op", b"")[:1]
            if op == b"\x02" and "conn" in inner and len(inner.get("time", b"")) == 8:
                conn_id = int.from_bytes(inner["conn"][:4], "little")
                sec, nsec = (int.from_bytes(inner["time"][i:i + 4], "little") for i in (0, 4))
                time_ns = sec * 1_000_000_000 + nsec
                held[conn_id].append((time_ns, chunk_pos, offset))
                alias.update(((chunk_pos, before), offset) for before in preceding)
                preceding = []
                counts[conn_id] += 1
                first_ns, last_ns = min(first_ns, time_ns), max(last_ns, time_ns)
            elif op == _OP_CONNECTION and "conn" in inner:
                preceding.append(offset)
                conn_id = int.from_bytes(inner["conn"][:4], "little")
                info = _fields(bytes(inner_data))
                with contextlib.suppress(KeyError, UnicodeDecodeError):
                    defined.setdefault(conn_id, (
                        normalize(inner.get("topic", b"").decode()),
                        normalize_msgtype(info["type"].decode()),
                        info["md5sum"].decode(),
                        info.get("message_definition", b"").decode()))
            offset = end
        per_chunk[chunk_pos] = (counts, first_ns, last_ns)

    listed = set(reader.chunks)
    if set(per_chunk) != listed:
        missing = sorted(set(per_chunk) - listed)
        extra = sorted(listed - set(per_chunk))
        if missing:
            return (f"the index lists {len(listed)} chunks; the chunk at offset {missing[0]} "
                    f"is not among them (bag header chunk_count or a chunk_info record)")
        return f"a chunk_info record points at offset {extra[0]}, which holds no chunk"
    for info in reader.chunk_infos:
        counts, first_ns, last_ns = per_chunk[info.pos]
        if dict(info.connection_counts) != dict(counts):
            return (f"chunk_info for the chunk at offset {info.pos}: message counts "
                    f"{dict(info.connection_counts)}, the chunk holds {dict(counts)}")
        # rosbags keeps end_time one past the last message.
        if counts and (info.start_time, info.end_time - 1) != (first_ns, last_ns):
            return (f"chunk_info for the chunk at offset {info.pos}: time range "
                    f"{info.start_time}..{info.end_time - 1} ns, its messages span "
                    f"{first_ns}..{last_ns} ns")
    connections = {c.id: c for c in reader.connections}
    lost = sorted(set(held) - set(connections))
    if lost:
        return (f"connection {lost[0]} has {len(held[lost[0]])} messages in the chunks but "
                f"no connection record in the index (bag header conn_count)")
    for conn_id, connection in connections.items():
        indexed = sorted(
            (entry.time, entry.chunk_pos,
             alias.get((entry.chunk_pos, entry.offset), entry.offset))
            for entry in reader.indexes.get(conn_id, []))
        actual = sorted(held.get(conn_id, []))
        if indexed != actual:
            wrong = next((a, b) for a, b in zip([*indexed, None], [*actual, None])
                         if a != b)
            return (f"index data of connection {conn_id} ({connection.topic}): "
                    f"{len(indexed)} entries, the chunks hold {len(actual)} messages "
                    f"(first difference: index {_entry(wrong[0])}, chunk {_entry(wrong[1])})")
        recorded = (connection.topic, connection.msgtype, connection.digest,
                    connection.msgdef.data)
        if conn_id in defined and defined[conn_id] != recorded:
            name = ("topic", "type", "md5sum", "message_definition")[
                next(i for i, (a, b) in enumerate(zip(recorded, defined[conn_id])) if a != b)]
            return (f"connection record {conn_id} in the index: {name} differs from the "
                    f"connection record in the chunks ({recorded[0]!r} vs "
                    f"{defined[conn_id][0]!r})")
    return None


def _entry(entry: tuple[int, int, int] | None) -> str:
    if entry is None:
        return "none"
    time_ns, chunk_pos, offset = entry
    return f"time {time_ns} ns at offset {offset} of the chunk at {chunk_pos}"
