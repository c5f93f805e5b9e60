"""A byte flipped in a ROS1 bag's index: the messages of the intact bag, or one error line.

The index of a ROS1 bag (the bag header's index_pos, conn_count and chunk_count; the
index-data records after each chunk; the connection and chunk-info records at the end)
is what rosbags reads to find messages, and it never checks it against the chunks. Each
case flips one field of a several-chunk bag made from the embedded run. The invariant:
berth either returns exactly the intact bag's messages (topic, bag time and bytes, and
the same records from BagSource) with one warning naming the file, or refuses with one
line naming it; never different messages without a word.
"""

from __future__ import annotations

import logging
import struct
from pathlib import Path

import pytest

from tests.badinput.conftest import short_bag
from tools.bags import BagSource
from tools.bags.inventory import inventory, open_bag
from tools.bags.ros1_records import _records
from tools.errors import BagError

# The middle one of the bag's chunks is damaged (so chunks remain on both sides).
CHUNK_BYTES = 16_000


@pytest.fixture(scope="module")
def intact(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Return a 0.2 s bag of the embedded run written in chunks of ~16 kB."""
    return short_bag(tmp_path_factory.mktemp("index") / "intact.bag", duration_s=0.2,
                     chunk_bytes=CHUNK_BYTES)


def _layout(data: bytes) -> list[tuple[bytes, int, int, int]]:
    """Return (op, record start, data start, end) of each top-level record."""
    out = []
    pos = 13
    for fields, payload, end in _records(memoryview(data), pos):
        out.append((fields["op"][:1], pos, end - len(payload), end))
        pos = end
    return out


def _field(data: bytes, start: int, name: bytes) -> int:
    """Return the file offset of a header field's value in the record starting at `start`."""
    (header_len,) = struct.unpack_from("<I", data, start)
    at = data.index(name + b"=", start + 4, start + 4 + header_len)
    return at + len(name) + 1


def _inner_field(data: bytes, data_at: int, name: bytes) -> int:
    """Return the file offset of a field's value inside a connection record's data."""
    return data.index(name + b"=", data_at) + len(name) + 1


def _positions(data: bytes) -> dict[str, tuple[int, int]]:
    """Return case -> (file offset, xor mask) for the fields of the index."""
    records = _layout(data)
    chunks = [r for r in records if r[0] == b"\x05"]
    assert len(chunks) >= 4, "the test bag needs several chunks"
    middle = records.index(chunks[len(chunks) // 2])
    index_data = records[middle + 1]  # the first index-data record of the middle chunk
    assert index_data[0] == b"\x04"
    infos = [r for r in records if r[0] == b"\x06"]
    info = infos[len(infos) // 2]
    connection = next(r for r in records if r[0] == b"\x07")
    header = records[0]
    entries = index_data[2]  # (sec, nsec, offset) triples, 12 bytes each
    return {
        "header-index_pos-low": (_field(data, header[1], b"index_pos"), 0x01),
        "header-index_pos-high": (_field(data, header[1], b"index_pos") + 3, 0xFF),
        "header-conn_count-smaller": (_field(data, header[1], b"conn_count"), 0x01),
        "header-chunk_count-smaller": (_field(data, header[1], b"chunk_count"), 0x02),
        "header-chunk_count-zero": (_field(data, header[1], b"chunk_count"), 0xFF),
        "index-data-conn-to-another": (_field(data, index_data[1], b"conn"), 0x01),
        "index-data-conn-to-none": (_field(data, index_data[1], b"conn") + 1, 0xFF),
        "index-data-count": (_field(data, index_data[1], b"count"), 0x01),
        "index-data-version": (_field(data, index_data[1], b"ver"), 0x02),
        # Record lengths between two chunks: a scan of the records loses its way here.
        "index-data-header-length": (index_data[1], 0x01),
        "index-data-data-length": (index_data[2] - 4, 0x01),
        "index-data-entry-sec": (entries, 0x01),
        "index-data-entry-nsec": (entries + 5, 0x10),
        "index-data-entry-offset": (entries + 8, 0x04),
        "index-data-entry-offset-high": (entries + 10, 0xFF),
        "chunk-info-chunk_pos": (_field(data, info[1], b"chunk_pos"), 0x01),
        "chunk-info-start_time": (_field(data, info[1], b"start_time"), 0x01),
        "chunk-info-end_time": (_field(data, info[1], b"end_time") + 4, 0x01),
        "chunk-info-count": (_field(data, info[1], b"count"), 0x01),
        "chunk-info-pair-conn": (info[2], 0x01),
        "chunk-info-pair-count": (info[2] + 4, 0x01),
        "connection-conn": (_field(data, connection[1], b"conn"), 0x01),
        "connection-topic": (_field(data, connection[1], b"topic") + 2, 0x20),
        "connection-type": (_inner_field(data, connection[2], b"type") + 3, 0x20),
        "connection-md5sum": (_inner_field(data, connection[2], b"md5sum"), 0x01),
        "connection-definition": (_inner_field(data, connection[2], b"message_definition")
                                  + 2, 0x20),
    }


CASES = ["header-index_pos-low", "header-index_pos-high", "header-conn_count-smaller",
         "header-chunk_count-smaller", "header-chunk_count-zero", "index-data-conn-to-another",
         "index-data-conn-to-none", "index-data-count", "index-data-version",
         "index-data-header-length", "index-data-data-length",
         "index-data-entry-sec", "index-data-entry-nsec", "index-data-entry-offset",
         "index-data-entry-offset-high", "chunk-info-chunk_pos", "chunk-info-start_time",
         "chunk-info-end_time", "chunk-info-count", "chunk-info-pair-conn",
         "chunk-info-pair-count", "connection-conn", "connection-topic", "connection-type",
         "connection-md5sum", "connection-definition"]


# One case per kind of damage runs by default (each case reads the bag four ways, ~0.6 s);
# `pytest -m slow` runs every one.
DEFAULT = {"header-index_pos-low", "header-chunk_count-smaller", "index-data-conn-to-another",
           "index-data-conn-to-none", "index-data-entry-offset", "index-data-data-length",
           "chunk-info-pair-count",
           "connection-conn", "connection-topic"}
PARAMS = [pytest.param(case, id=case, marks=() if case in DEFAULT else pytest.mark.slow)
          for case in CASES]


def _messages(path: Path) -> list[tuple[str, str, int, bytes]]:
    with open_bag(path) as reader:
        return [(c.topic, c.msgtype, ns, bytes(d)) for c, ns, d in reader.messages()]


def _rosbags_view(path: Path) -> object:
    """Return what rosbags alone reads from a bag (no check), or the error it raises."""
    from rosbags.rosbag1 import Reader

    try:
        with Reader(path) as reader:
            return ([(c.topic, ns, bytes(d)) for c, ns, d in reader.messages()],
                    [(c.id, c.topic, c.msgtype, c.digest, c.msgdef.data, c.msgcount)
                     for c in reader.connections],
                    reader.start_time, reader.end_time,
                    {t: i.msgcount for t, i in reader.topics.items()})
    except Exception as err:
        return type(err).__name__


def _records_of(path: Path) -> list[tuple[int, str, str]]:
    return [(r.stamp_ns, r.kind.value, r.topic) for r in BagSource(path)]


@pytest.fixture(scope="module")
def reference(intact: Path) -> dict[str, object]:
    """Return what berth and rosbags read from the intact bag."""
    return {"messages": sorted(_messages(intact)), "records": _records_of(intact),
            "counts": {t.topic: t.count for t in inventory(intact).topics},
            "rosbags": _rosbags_view(intact)}


@pytest.mark.parametrize("case", PARAMS)
def test_a_flipped_index_byte_gives_the_intact_messages_or_one_error(
        case: str, intact: Path, reference: dict[str, object], tmp_path: Path,
        caplog: pytest.LogCaptureFixture) -> None:
    good = intact.read_bytes()
    offset, mask = _positions(good)[case]
    damaged = bytearray(good)
    damaged[offset] ^= mask
    bag = tmp_path / "flipped.bag"
    bag.write_bytes(bytes(damaged))
    with caplog.at_level(logging.WARNING):
        try:
            got = _messages(bag)
            source = BagSource(bag)
            records = [(r.stamp_ns, r.kind.value, r.topic) for r in source]
            counts = {t.topic: t.count for t in source.inventory.topics}
        except BagError as err:
            assert "\n" not in str(err) and str(bag) in str(err), str(err)
            return
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert sorted(got) == reference["messages"], f"{case}: different messages"
    assert records == reference["records"]
    assert counts == reference["counts"]
    named = [w for w in warnings if str(bag) in w]
    if _rosbags_view(bag) != reference["rosbags"]:
        # The damage changed what rosbags reads: berth must have noticed and said so once.
        assert len(named) == 1, (case, warnings)
    else:
        assert len(named) <= 1, warnings  # a field rosbags ignores (a later record's ver)


def test_most_cases_change_what_rosbags_reads(intact: Path, reference: dict[str, object],
                                              tmp_path: Path) -> None:
    # The corpus must exercise the check: rosbags alone reads these wrongly or fails.
    good = intact.read_bytes()
    changed = []
    for case, (offset, mask) in _positions(good).items():
        damaged = bytearray(good)
        damaged[offset] ^= mask
        bag = tmp_path / f"{case}.bag"
        bag.write_bytes(bytes(damaged))
        view = _rosbags_view(bag)
        if view != reference["rosbags"]:
            changed.append((case, isinstance(view, str)))
    silent = [case for case, raised in changed if not raised]
    assert len(changed) >= len(CASES) - 4, changed
    assert len(silent) >= 8, silent  # wrong answers with no error, without berth's check


def test_an_intact_bag_is_read_through_its_index_without_a_warning(
        intact: Path, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        assert len(_messages(intact)) > 50
    assert not caplog.records, [r.getMessage() for r in caplog.records]


def test_the_warning_names_the_field_that_disagrees(
        intact: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    good = intact.read_bytes()
    offset, mask = _positions(good)["index-data-conn-to-none"]
    damaged = bytearray(good)
    damaged[offset] ^= mask
    bag = tmp_path / "flipped.bag"
    bag.write_bytes(bytes(damaged))
    with caplog.at_level(logging.WARNING):
        _messages(bag)
    (warning,) = [r.getMessage() for r in caplog.records]
    assert "index disagrees with the chunks" in warning and "index data" in warning, warning
