"""Cut-off ROS1 bags are read up to their last complete message, and `berth bag repair`.

The embedded run is cut at 10 %, 50 % and 99 % of its bytes, as a power loss leaves a
recording: no index, the last chunk half written. Which messages lie wholly before the
cut is worked out independently of berth's scanner, from the intact bag's own index
(rosbags' chunk positions and per-message offsets).
"""

from __future__ import annotations

import json
import logging
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Reader

from tools.bags import BagSource, TopicKind
from tools.cli.main import main as berth

ROOT = Path(__file__).resolve().parents[2]
DOCKING = ROOT / "datasets" / "pool_docking" / "run.bag"
CUTS = (0.10, 0.50, 0.99)

Message = tuple[str, int, int]  # topic, bag time ns, crc32 of the serialized bytes


def _record_end(content: bytes, start: int) -> int:
    (header_len,) = struct.unpack_from("<I", content, start)
    (data_len,) = struct.unpack_from("<I", content, start + 4 + header_len)
    return start + 8 + header_len + data_len


@pytest.fixture(scope="module")
def messages_by_end() -> list[tuple[int, Message]]:
    """Return every message of the intact run with the file offset where its record ends."""
    content = DOCKING.read_bytes()
    reader = Reader(DOCKING)
    reader.open()
    try:
        topics = {c.id: c.topic for c in reader.connections}
        ends: dict[tuple[int, int], list[int]] = {}
        for conn_id, entries in reader.indexes.items():
            for entry in entries:
                # Chunk record: header, then its (uncompressed) data; offsets count from it.
                (chunk_header_len,) = struct.unpack_from("<I", content, entry.chunk_pos)
                data_at = entry.chunk_pos + 8 + chunk_header_len
                ends.setdefault((conn_id, entry.time), []).append(
                    _record_end(content, data_at + entry.offset))
        out = []
        for connection, time_ns, data in reader.messages():
            end = ends[(connection.id, time_ns)].pop(0)
            out.append((end, (topics[connection.id], time_ns, zlib.crc32(data))))
    finally:
        reader.close()
    return out


def _cut(tmp_path: Path, fraction: float) -> Path:
    content = DOCKING.read_bytes()
    path = tmp_path / f"cut_{round(fraction * 100)}.bag"
    path.write_bytes(content[: int(len(content) * fraction)])
    return path


def _read(path: Path) -> list[Message]:
    with AnyReader([path]) as reader:
        return sorted((c.topic, t, zlib.crc32(data)) for c, t, data in reader.messages())


@pytest.mark.parametrize("fraction", CUTS)
def test_repair_keeps_every_message_that_ended_before_the_cut(
        tmp_path: Path, fraction: float, messages_by_end: list[tuple[int, Message]],
        capsys: pytest.CaptureFixture[str]) -> None:
    cut = _cut(tmp_path, fraction)
    with pytest.raises(Exception):  # noqa: B017 - any error: the indexed reader refuses it
        Reader(cut).open()
    fixed = tmp_path / "fixed.bag"
    assert berth(["bag", "repair", str(cut), str(fixed)]) == 0
    assert "recovered" in capsys.readouterr().out
    size = cut.stat().st_size
    expected = sorted(message for end, message in messages_by_end if end <= size)
    assert len(expected) > 0.9 * fraction * len(messages_by_end)
    assert _read(fixed) == expected


def test_berth_reads_a_cut_bag_directly_with_one_warning(
        tmp_path: Path, messages_by_end: list[tuple[int, Message]],
        caplog: pytest.LogCaptureFixture) -> None:
    cut = _cut(tmp_path, 0.5)
    with caplog.at_level(logging.WARNING):
        source = BagSource(cut, kinds=[TopicKind.IMU, TopicKind.IMAGE])
        imu = [item for item in source.records(only=(TopicKind.IMU,))]
        images = sum(1 for _ in source.records(only=(TopicKind.IMAGE,)))
    warnings = [r.getMessage() for r in caplog.records if "recovered" in r.getMessage()]
    assert len(warnings) == 1 and str(cut) in warnings[0]
    size = cut.stat().st_size
    before_cut = [m for end, m in messages_by_end if end <= size]
    assert len(imu) == sum(1 for topic, _, _ in before_cut if topic == source.topic(TopicKind.IMU))
    assert images == sum(1 for topic, _, _ in before_cut
                         if topic == source.topic(TopicKind.IMAGE))


def test_repair_refuses_an_existing_output_and_a_file_that_is_not_a_bag(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cut = _cut(tmp_path, 0.1)
    existing = tmp_path / "existing.bag"
    existing.write_bytes(b"keep me")
    assert berth(["bag", "repair", str(cut), str(existing)]) == 1
    assert existing.read_bytes() == b"keep me"
    text = tmp_path / "notes.txt"
    text.write_text("not a bag\n")
    assert berth(["bag", "repair", str(text), str(tmp_path / "out.bag")]) == 1
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all(line.startswith("berth: error: ") for line in err)
    assert not (tmp_path / "out.bag").exists()


@pytest.fixture(scope="module")
def imu_mcap(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[bytes]]:
    """Return an MCAP of the embedded run's first 400 IMU samples and their raw bytes."""
    from tools.bags import BagWriter

    source = BagSource(DOCKING, kinds=[TopicKind.IMU])
    path = tmp_path_factory.mktemp("mcap") / "imu.mcap"
    with BagWriter(path) as writer:
        for i, item in enumerate(source):
            if i == 400:
                break
            writer.write_imu("/imu", item.record, "imu_link")  # type: ignore[arg-type]
    with AnyReader([path]) as reader:
        raw = [bytes(data) for _, _, data in reader.messages()]
    return path, raw


@pytest.mark.parametrize("fraction", CUTS)
def test_a_cut_mcap_reads_back_every_message_that_ended_before_the_cut(
        tmp_path: Path, fraction: float, imu_mcap: tuple[Path, list[bytes]]) -> None:
    path, raw = imu_mcap
    content = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(content[: int(len(content) * fraction)])
    size = cut.stat().st_size
    # A message record ends with its payload: find each one's end in the intact file.
    ends = [content.find(data) + len(data) for data in raw]
    assert all(end > len(data) for end, data in zip(ends, raw, strict=True))
    expected = [data for end, data in zip(ends, raw, strict=True) if end <= size]
    fixed = tmp_path / "fixed.mcap"
    assert berth(["bag", "repair", str(cut), str(fixed)]) == 0
    with AnyReader([fixed]) as reader:
        got = [bytes(data) for _, _, data in reader.messages()]
    assert got == expected and len(got) >= int(0.9 * fraction * len(raw))


def test_replay_of_a_cut_bag_completes_with_the_recovery_warning(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cut = _cut(tmp_path, 0.1)
    out = tmp_path / "replay"
    done = subprocess.run(
        [sys.executable, "-m", "tools.cli.main", "replay", str(cut), "--no-mcap", "--json",
         "--out", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert done.returncode == 0, done.stderr
    warnings = [line for line in done.stderr.splitlines() if "recovered" in line]
    assert len(warnings) == 1 and str(cut) in warnings[0]
    metrics = json.loads(done.stdout)
    recovered_s = float(warnings[0].split(" s of recording")[0].rsplit(" ", 1)[-1])
    assert abs(recovered_s - metrics["duration_s"]) < 0.5, warnings[0]
    # 10 % of the run is about 4 s of it: the replay covered what was recovered.
    assert metrics["frames"] > 30 and metrics["duration_s"] > 3.0
    assert (out / "estimate.tum").stat().st_size > 0
