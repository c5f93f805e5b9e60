"""The records of a ROS1 bag (format v2.0), parsed without its index (pure, no file I/O).

A record is a length-prefixed header of `name=value` fields then length-prefixed data;
chunks hold connection and message-data records, possibly bz2- or lz4-compressed.
`tools.bags.repair` scans a cut-off bag with these, `tools.bags.index_check` checks an
intact one's index against them.
"""

from __future__ import annotations

import bz2
import struct
from collections.abc import Iterator
from dataclasses import dataclass

__all__ = ["ROS1_MAGIC", "RecoveredConnection"]

ROS1_MAGIC = b"#ROSBAG V2.0\n"

# Record opcodes of the ROS1 bag format v2.0.
_OP_MSG_DATA = 0x02
_OP_CHUNK = 0x05
_OP_CONNECTION = 0x07


@dataclass(frozen=True)
class RecoveredConnection:
    """A connection record: the topic, its type and what the recorder stored with it."""

    conn_id: int
    topic: str
    msgtype: str
    md5sum: str
    msgdef: str
    callerid: str | None
    latching: int | None


def _fields(header: bytes) -> dict[str, bytes]:
    """Split a record header (length-prefixed `name=value` fields) into a dict."""
    fields: dict[str, bytes] = {}
    i = 0
    while i + 4 <= len(header):
        (length,) = struct.unpack_from("<I", header, i)
        i += 4
        name, _, value = header[i:i + length].partition(b"=")
        fields[name.decode("latin-1")] = value
        i += length
    return fields


def _records(buffer: bytes | memoryview,
             start: int = 0) -> Iterator[tuple[dict[str, bytes], memoryview, int]]:
    """Yield (header fields, data, end offset) of each complete record from `start` on."""
    view = memoryview(buffer)
    pos = start
    while pos + 4 <= len(view):
        (header_len,) = struct.unpack_from("<I", view, pos)
        data_at = pos + 4 + header_len
        if data_at + 4 > len(view):
            return
        (data_len,) = struct.unpack_from("<I", view, data_at)
        end = data_at + 4 + data_len
        if end > len(view):
            # The header is complete but the data is not: let the caller see the header.
            yield _fields(bytes(view[pos + 4:data_at])), view[data_at + 4:], -1
            return
        yield _fields(bytes(view[pos + 4:data_at])), view[data_at + 4:end], end
        pos = end


class _DamagedRecordError(Exception):
    """A record whose fields cannot be parsed: the scan ends before it."""


def _connection(fields: dict[str, bytes], data: memoryview) -> RecoveredConnection:
    try:
        return _parse_connection(fields, data)
    except (KeyError, IndexError, ValueError, struct.error) as err:  # UnicodeDecodeError too
        raise _DamagedRecordError(f"connection record: {err!r}") from err


def _message_key(fields: dict[str, bytes]) -> tuple[int, int]:
    """Return (connection id, time ns) of a message-data record."""
    try:
        return int(struct.unpack("<I", fields["conn"])[0]), _time_ns(fields["time"])
    except (KeyError, struct.error) as err:
        raise _DamagedRecordError(f"message record: {err!r}") from err


def _parse_connection(fields: dict[str, bytes], data: memoryview) -> RecoveredConnection:
    info = _fields(bytes(data))
    latching = info.get("latching")
    return RecoveredConnection(
        conn_id=struct.unpack("<I", fields["conn"])[0],
        topic=fields.get("topic", info.get("topic", b"")).decode(),
        msgtype=info["type"].decode(),
        md5sum=info["md5sum"].decode(),
        msgdef=info.get("message_definition", b"").decode(),
        callerid=info["callerid"].decode() if "callerid" in info else None,
        latching=int(latching.decode() or 0) if latching is not None else None,
    )


def _time_ns(value: bytes) -> int:
    sec, nsec = struct.unpack("<II", value)
    return int(sec) * 1_000_000_000 + int(nsec)


def _chunk_payload(compression: bytes, data: memoryview, complete: bool) -> bytes:
    """Return the (possibly partial) uncompressed content of a chunk."""
    if compression == b"none":
        return bytes(data)
    if compression == b"bz2":
        # A stream decompressor hands out what the available blocks hold.
        decompressor = bz2.BZ2Decompressor()
        try:
            return decompressor.decompress(bytes(data))
        except (OSError, EOFError, ValueError):
            return b""
    if compression == b"lz4" and complete:
        import lz4.frame

        try:
            return bytes(lz4.frame.decompress(bytes(data)))
        except RuntimeError:  # lz4's error for damaged frames
            return b""
    return b""
