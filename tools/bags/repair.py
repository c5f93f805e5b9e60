"""Recover ROS1 bags cut off by a power loss or a killed recorder (what `rosbag reindex` does).

A ROS1 bag keeps its index (connection and chunk-info records) at the end, and the file
header points to it. A recorder that dies leaves the header pointing past the end of the
file and the last chunk half written, so an indexed reader refuses the whole bag. The
records themselves are self-delimiting, though: scanning them from the start finds every
connection and every message up to the last complete one, also inside a partial chunk
(uncompressed or bz2; an lz4 chunk counts only when complete).

`scan_ros1` yields what a scan finds; `repair_ros1` writes it as a new indexed bag with
rosbags' writer; `recovered_copy` keeps one repaired temporary copy per damaged file for
`BagSource`, which then reads the bag as if it were whole (with one warning).
"""

from __future__ import annotations

import contextlib
import logging
import mmap
import os
import struct
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tools.bags.ros1_records import (
    _OP_CHUNK,
    _OP_CONNECTION,
    _OP_MSG_DATA,
    ROS1_MAGIC,
    RecoveredConnection,
    _chunk_payload,
    _connection,
    _DamagedRecordError,
    _message_key,
    _records,
)
from tools.errors import BagError

__all__ = ["MCAP_MAGIC", "ROS1_MAGIC", "RecoveredConnection", "RepairReport", "is_mcap",
           "is_ros1", "recovered_copy", "repair_bag", "repair_mcap", "repair_ros1", "scan_ros1"]

_LOG = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"

# MCAP opcodes: header, footer, schema, channel, message, chunk, data end.
_MCAP_HEADER, _MCAP_FOOTER, _MCAP_CHUNK, _MCAP_DATA_END = 0x01, 0x02, 0x06, 0x0F
_MCAP_INNER = (0x03, 0x04, 0x05)

@dataclass(frozen=True)
class RepairReport:
    """What a scan recovered.

    Attributes:
        messages: complete messages found.
        connections: topics found.
        bytes_scanned: bytes of the file that hold complete records, or complete messages
            of a partial chunk.
        file_bytes: the file's size.
        first_ns, last_ns: earliest and latest message time recovered, ns (0 when none).
        partial_chunk: the file ends inside a chunk (its complete messages were kept).
    """

    messages: int
    connections: int
    bytes_scanned: int
    file_bytes: int
    first_ns: int
    last_ns: int
    partial_chunk: bool

    @property
    def fraction(self) -> float:
        """Return the share of the file that was recovered (0..1)."""
        return self.bytes_scanned / self.file_bytes if self.file_bytes else 0.0

    @property
    def duration_s(self) -> float:
        """Return the span of the recovered messages, s."""
        return (self.last_ns - self.first_ns) * 1e-9 if self.messages else 0.0

    def describe(self, path: Path | str, reason: str = "truncated or unindexed bag") -> str:
        """Return one line saying why `path` was scanned and how much was recovered."""
        return (f"{path}: {reason}; recovered {self.messages} messages "
                f"on {self.connections} topics, {self.duration_s:.1f} s of recording up to "
                f"bag time {self.last_ns * 1e-9:.3f} s "
                f"({_size(self.bytes_scanned)} of {_size(self.file_bytes)})")


def _size(count: int) -> str:
    return f"{count / 1e6:.1f} MB" if count >= 1_000_000 else f"{count / 1e3:.1f} kB"


def _starts_with(path: Path, magic: bytes) -> bool:
    try:
        with path.open("rb") as stream:
            return stream.read(len(magic)) == magic
    except OSError:
        return False


def is_ros1(path: Path) -> bool:
    """Return True when the file starts with the ROS1 bag v2.0 magic."""
    return path.is_file() and _starts_with(path, ROS1_MAGIC)


def is_mcap(path: Path) -> bool:
    """Return True when the file starts with the MCAP magic."""
    return path.is_file() and _starts_with(path, MCAP_MAGIC)


def scan_ros1(path: Path) -> Iterator[tuple[str, Any]]:
    """Scan a ROS1 bag's records in file order, without its index.

    Yields:
        ("connection", RecoveredConnection) for each new connection, ("message",
        (conn_id, time_ns, raw bytes)) for each complete message, and last
        ("report", RepairReport).

    Raises:
        BagError: the file is not a ROS1 v2.0 bag or cannot be read.
    """
    if not is_ros1(path):
        raise BagError(f"{path}: not a ROS1 bag (no '#ROSBAG V2.0' magic)")
    try:
        with path.open("rb") as stream:
            # The map pages the file in as the scan goes: a large bag is not loaded whole.
            mapped = mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ)
            try:
                yield from _scan(memoryview(mapped))
            finally:
                # A record view still referenced (by a traceback) makes close() fail:
                # that must not mask the real error; the map is freed with the last view.
                with contextlib.suppress(BufferError):
                    mapped.close()
    except (OSError, ValueError) as err:
        raise BagError(f"{path}: cannot read ({err})") from err


def _scan(content: memoryview) -> Iterator[tuple[str, Any]]:
    """Scan the records of a mapped ROS1 bag (see `scan_ros1`)."""
    connections: dict[int, RecoveredConnection] = {}
    messages = 0
    first_ns = last_ns = 0
    scanned = len(ROS1_MAGIC)
    partial = False

    def inner(payload: bytes, base: int) -> Iterator[tuple[str, Any]]:
        nonlocal messages, first_ns, last_ns, scanned
        for fields, data, end in _records(payload):
            if end < 0:
                return
            op = fields.get("op", b"\x00")[:1]
            if op == bytes([_OP_CONNECTION]):
                conn = _connection(fields, data)
                if conn.conn_id not in connections:
                    connections[conn.conn_id] = conn
                    yield "connection", conn
            elif op == bytes([_OP_MSG_DATA]):
                conn_id, time_ns = _message_key(fields)
                if conn_id not in connections:
                    continue
                messages += 1
                # Latched messages (/tf_static) may carry time 0: the span starts at the
                # first real stamp.
                if time_ns > 0:
                    first_ns = time_ns if first_ns == 0 else min(first_ns, time_ns)
                last_ns = max(last_ns, time_ns)
                if base >= 0:
                    scanned = base + end
                yield "message", (conn_id, time_ns, bytes(data))

    try:
        for fields, data, end in _records(content, len(ROS1_MAGIC)):
            op = fields.get("op", b"\x00")[:1]
            complete = end >= 0
            if op == bytes([_OP_CHUNK]):
                payload = _chunk_payload(fields.get("compression", b"none"), data, complete)
                # Uncompressed partial chunks map bytes one to one: count what was recovered.
                base = (len(content) - len(data)) if not complete and fields.get(
                    "compression") == b"none" else -1
                yield from inner(payload, base)
                if not complete:
                    partial = True
                    break
                scanned = end
            elif op == bytes([_OP_CONNECTION]) and complete:
                conn = _connection(fields, data)
                if conn.conn_id not in connections:
                    connections[conn.conn_id] = conn
                    yield "connection", conn
                scanned = end
            elif complete:
                scanned = end
            else:
                break
    except _DamagedRecordError as err:
        # Bytes damaged in mid-file: what came before is kept, as after a cut.
        _LOG.debug("scan stopped at a damaged record: %s", err)
        partial = True
    yield "report", RepairReport(messages, len(connections), scanned, len(content), first_ns,
                                 last_ns, partial)


def repair_ros1(source: Path, target: Path) -> RepairReport:
    """Write the messages a scan of `source` recovers as a new, indexed ROS1 bag.

    The target is written beside itself under a temporary name and renamed when
    complete, so a failure leaves no partial file.

    Args:
        source: the damaged (or whole) ROS1 bag.
        target: the bag to write; must not exist.

    Returns:
        What was recovered.

    Raises:
        BagError: the source is not a ROS1 bag, holds no complete message, or the target
            exists or cannot be written.
    """
    from rosbags.rosbag1 import Writer, WriterError
    from rosbags.typesys.msg import normalize_msgtype

    _check_target(source, target)
    staging = target.with_name(f".{target.name}.partial.bag")
    staging.unlink(missing_ok=True)
    report: RepairReport | None = None
    try:
        writer = Writer(staging)
        writer.open()
        try:
            out: dict[int, Any] = {}
            for kind, item in scan_ros1(source):
                if kind == "connection":
                    out[item.conn_id] = writer.add_connection(
                        item.topic, normalize_msgtype(item.msgtype), msgdef=item.msgdef,
                        md5sum=item.md5sum, callerid=item.callerid, latching=item.latching)
                elif kind == "message":
                    conn_id, time_ns, data = item
                    writer.write(out[conn_id], time_ns, data)
                else:
                    report = item
        finally:
            writer.close()
        assert report is not None
        if report.messages == 0:
            raise BagError(f"{source}: no complete message to recover")
        os.replace(staging, target)
    except (OSError, WriterError) as err:
        raise BagError(f"{target}: cannot write the repaired bag ({err})") from err
    finally:
        staging.unlink(missing_ok=True)
    return report


def _mcap_records(content: memoryview, pos: int) -> Iterator[tuple[int, int, int]]:
    """Yield (opcode, start, end) of each MCAP record from `pos`; end -1 for a cut one."""
    while pos + 9 <= len(content):
        op = content[pos]
        (length,) = struct.unpack_from("<Q", content, pos + 1)
        end = pos + 9 + length
        if end > len(content):
            yield op, pos, -1
            return
        yield op, pos, end
        pos = end


def repair_mcap(source: Path, target: Path) -> RepairReport:
    """Write the complete records of a cut-off MCAP file as a readable MCAP file.

    Complete chunks are kept as they are; from a chunk cut off mid-way, the complete
    schema, channel and message records are kept when it is uncompressed (a cut
    compressed chunk cannot be decoded and is dropped). A data-end record and a footer
    without a summary close the file, which readers then scan linearly.

    Args:
        source: the damaged MCAP file.
        target: the file to write; must not exist.

    Returns:
        What was recovered (counted by reading the result back).

    Raises:
        BagError: the source is not MCAP, holds no complete message, or the target exists
            or cannot be written.
    """
    if not is_mcap(source):
        raise BagError(f"{source}: not an MCAP file (no MCAP magic)")
    _check_target(source, target)
    staging = target.with_name(f".{target.name}.partial.mcap")
    kept = 0
    partial = False
    try:
        with source.open("rb") as stream, mmap.mmap(stream.fileno(), 0,
                                                    access=mmap.ACCESS_READ) as mapped:
            content = memoryview(mapped)
            try:
                with staging.open("wb") as out:
                    out.write(MCAP_MAGIC)
                    for op, start, end in _mcap_records(content, len(MCAP_MAGIC)):
                        if op in (_MCAP_DATA_END, _MCAP_FOOTER):
                            break
                        if end >= 0:
                            out.write(content[start:end])
                            kept = end
                            continue
                        if op == _MCAP_CHUNK:
                            partial = True
                            kept = max(kept, _salvage_chunk(content, start, out))
                        break
                    # Data end (crc 0: not computed) and a footer with no summary section.
                    out.write(struct.pack("<BQI", _MCAP_DATA_END, 4, 0))
                    out.write(struct.pack("<BQQQI", _MCAP_FOOTER, 20, 0, 0, 0))
                    out.write(MCAP_MAGIC)
            finally:
                content.release()
        from rosbags.highlevel import AnyReader

        with AnyReader([staging]) as reader:
            messages, last_ns = reader.message_count, max(reader.end_time - 1, 0)
            first_ns, topics = reader.start_time, len(reader.topics)
        if messages == 0:
            raise BagError(f"{source}: no complete message to recover")
        os.replace(staging, target)
    except OSError as err:
        raise BagError(f"{target}: cannot write the repaired file ({err})") from err
    except BagError:
        raise
    except Exception as err:  # rosbags' reader errors: the salvage is not readable
        raise BagError(f"{source}: the recovered records are not readable ({err})") from err
    finally:
        staging.unlink(missing_ok=True)
    return RepairReport(messages, topics, kept, source.stat().st_size, first_ns, last_ns,
                        partial)


def _salvage_chunk(content: memoryview, start: int, out: Any) -> int:
    """Write the complete inner records of a cut uncompressed chunk; return the end kept."""
    # Chunk: start, end (u64), uncompressed size (u64), crc (u32), compression, records.
    head = start + 9 + 8 + 8 + 8 + 4
    if head + 4 > len(content):
        return 0
    (compression_len,) = struct.unpack_from("<I", content, head)
    records_at = head + 4 + compression_len + 8
    if records_at > len(content) or bytes(content[head + 4:records_at - 8]) != b"":
        return 0
    kept = 0
    for op, inner_start, inner_end in _mcap_records(content, records_at):
        if inner_end < 0:
            break
        if op in _MCAP_INNER:
            out.write(content[inner_start:inner_end])
            kept = inner_end
    return kept


def _check_target(source: Path, target: Path) -> None:
    if target.exists():
        raise BagError(f"{target}: already exists (choose another output)")
    if target.resolve() == source.resolve():
        raise BagError(f"{target}: the output must not be the input")


def repair_bag(source: Path, target: Path) -> RepairReport:
    """Repair a ROS1 bag or an MCAP file, whichever `source` is (see the two functions).

    Raises:
        BagError: the source is neither, or as `repair_ros1` / `repair_mcap`.
    """
    if is_mcap(source):
        return repair_mcap(source, target)
    if is_ros1(source):
        return repair_ros1(source, target)
    if source.is_file() and source.stat().st_size == 0:
        raise BagError(f"{source}: empty file (0 bytes), not a bag")
    raise BagError(f"{source}: not a ROS1 bag or an MCAP file (no '#ROSBAG V2.0' or MCAP magic)")


_COPIES: dict[tuple[str, int, int], tuple[Path, RepairReport]] = {}
_COPY_DIR: tempfile.TemporaryDirectory[str] | None = None


def recovered_copy(path: Path, reason: str | None = None,
                   require: tuple[int, int] = (0, 0)) -> tuple[Path, RepairReport]:
    """Return a repaired temporary copy of a damaged ROS1 or MCAP bag (once per file version).

    The first call per file logs one warning saying why (`reason`, default: truncated or
    unindexed) and how much was recovered; the copies live in one temporary directory
    removed when the process exits. `require` is (bytes, messages) the scan must reach.

    Raises:
        BagError: as `repair_ros1`.
    """
    global _COPY_DIR
    stat = path.stat()
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    if key not in _COPIES:
        if _COPY_DIR is None:
            _COPY_DIR = tempfile.TemporaryDirectory(prefix="berth-recovered-")
        suffix = ".mcap" if is_mcap(path) else ".bag"
        target = Path(_COPY_DIR.name) / f"{len(_COPIES)}-{path.stem}{suffix}"
        report = repair_bag(path, target)
        if report.bytes_scanned < require[0] or report.messages < require[1]:
            target.unlink(missing_ok=True)
            raise BagError(f"{path}: {reason or 'index unreadable'}, and a scan of the records "
                           f"stops at offset "
                           f"{report.bytes_scanned} of {require[0]} with {report.messages} "
                           f"of {require[1]} messages")
        described = report.describe(path) if reason is None else report.describe(path, reason)
        _LOG.warning("%s; reading what was recovered (`berth bag repair` writes a copy)",
                     described)
        _COPIES[key] = (target, report)
    return _COPIES[key]
