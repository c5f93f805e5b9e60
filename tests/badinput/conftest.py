"""Build bad inputs at test time from the embedded run (no binaries in the repository)."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer

from tools.cli.main import main as berth

RUN_DIR = Path(__file__).resolve().parents[2] / "datasets" / "pool_docking"
RUN_BAG = RUN_DIR / "run.bag"

# edit(topic, msg, bag_ns) -> (msg, bag_ns) to write, or None to drop the message.
Edit = Callable[[str, Any, int], "tuple[Any, int] | None"]


def short_bag(out: Path, duration_s: float = 2.0, edit: Edit | None = None,
              drop_topics: tuple[str, ...] = (), chunk_bytes: int | None = None) -> Path:
    """Write the first `duration_s` of the embedded run to `out`, each message edited.

    `chunk_bytes` starts a new chunk after that many bytes (rosbags' default: 1 MiB).
    """
    with AnyReader([RUN_BAG]) as reader:
        first_ns = min(ns for _, ns, _ in reader.messages() if ns > 0)
        stop_ns = first_ns + int(duration_s * 1e9)
        writer = Writer(out)
        if chunk_bytes is not None:
            writer.chunk_threshold = chunk_bytes
        with writer:
            connections = {}
            for conn in reader.connections:
                if conn.topic in drop_topics:
                    continue
                connections[conn.id] = writer.add_connection(
                    conn.topic, conn.msgtype, msgdef=conn.msgdef.data, md5sum=conn.digest,
                    latching=getattr(conn.ext, "latching", None))
            for conn, bag_ns, data in reader.messages():
                if conn.id not in connections:
                    continue
                if bag_ns > stop_ns:
                    break
                if edit is not None:
                    msg = reader.deserialize(data, conn.msgtype)
                    edited = edit(conn.topic, msg, bag_ns)
                    if edited is None:
                        continue
                    msg, bag_ns = edited
                    data = reader.typestore.serialize_ros1(msg, conn.msgtype)
                writer.write(connections[conn.id], bag_ns, data)
    return out


def run_folder(folder: Path, **kwargs: Any) -> Path:
    """Make a run folder (a short bag plus world/camera/boat.yaml copies); return the bag."""
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("world.yaml", "camera.yaml", "boat.yaml"):
        shutil.copy(RUN_DIR / name, folder / name)
    return short_bag(folder / "run.bag", **kwargs)


def run_berth(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    """Run `berth ARGV`; return the exit code and the stderr lines."""
    code = berth(argv)
    err = capsys.readouterr().err
    return code, [line for line in err.splitlines() if line.strip()]


def assert_one_error(code: int, lines: list[str], *needles: str) -> str:
    """Assert exit 1 and exactly one `berth: error:` line holding every needle."""
    assert code == 1, lines
    errors = [line for line in lines if line.startswith("berth: error:")]
    assert len(errors) == 1 and len(lines) == 1, lines
    if os.environ.get("BERTH_CORPUS_LOG"):
        with open(os.environ["BERTH_CORPUS_LOG"], "a") as log:
            log.write(json.dumps([os.environ.get("PYTEST_CURRENT_TEST", ""), errors[0],
                                  needles]) + "\n")
    # A value needle ("0", "-1") must match the message itself, not a digit of a path.
    paths = [n for n in needles if "/" in n and n in errors[0]]
    message = errors[0]
    for path in sorted(paths, key=len, reverse=True):
        message = message.replace(path, "<path>")
    for needle in needles:
        assert needle in (errors[0] if needle in paths else message), (needle, errors[0])
    return errors[0]


@pytest.fixture(scope="session")
def frame_jpeg(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Return the embedded run's first camera frame that shows tags, as the JPEG it was recorded."""
    with AnyReader([RUN_BAG]) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("/compressed")]
        # Frame 40: the boat is in the pool facing the dock, tags in view.
        for index, (conn, _, data) in enumerate(reader.messages(connections=conns)):
            if index == 40:
                msg = reader.deserialize(data, conn.msgtype)
                break
    path = tmp_path_factory.mktemp("frame") / "frame.jpg"
    path.write_bytes(bytes(msg.data))
    return path


@pytest.fixture(scope="session")
def frame_png(frame_jpeg: Path) -> Path:
    """Return the same frame as a PNG (lossless: the decoder's other path)."""
    import cv2

    path = frame_jpeg.with_suffix(".png")
    cv2.imwrite(str(path), cv2.imread(str(frame_jpeg), cv2.IMREAD_UNCHANGED))
    return path
