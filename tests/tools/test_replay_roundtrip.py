"""berth reads back its own estimate.mcap the way it wrote it (DESIGN.md, "Pixels").

The embedded run is replayed for one second (berth's detector on the images); its
estimate.mcap detections are then replayed with `--detections precomputed`. The second
run must be given the very observations the first one used, corner for corner.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from tags.types import ImageFrame, TagDetections
from tools.bags import BagSource, TopicKind, decode_image
from tools.cli.main import main as berth

ROOT = Path(__file__).resolve().parents[2]
DATASET = ROOT / "datasets" / "pool_docking"
DOCKING = DATASET / "run.bag"
TOPIC = "/berth/tag_detections"


@pytest.fixture(scope="module")
def first_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("roundtrip") / "images"
    code = berth(["replay", str(DOCKING), "--detections", "images", "--max-duration", "1.0",
                  "--out", str(out), "--json"])
    assert code == 0
    return out


@pytest.fixture(scope="module")
def second_run(first_run: Path) -> Path:
    out = first_run.parent / "precomputed"
    code = berth(["replay", str(first_run / "estimate.mcap"), "--detections", "precomputed",
                  "--world", str(DATASET / "world.yaml"), "--camera",
                  str(DATASET / "camera.yaml"), "--boat", str(DATASET / "boat.yaml"),
                  "--out", str(out), "--json"])
    assert code == 0
    return out


def _detections(mcap: Path) -> dict[int, TagDetections]:
    source = BagSource(mcap, kinds=[TopicKind.TAGS], topics={"tags": TOPIC})
    return {item.stamp_ns: item.record for item in source  # type: ignore[misc]
            if isinstance(item.record, TagDetections)}


def _corners_by_id(detections: TagDetections) -> dict[int, np.ndarray]:
    return {d.tag_id: d.corners_px for d in detections.corners}


@pytest.fixture(scope="module")
def first_frame(first_run: Path) -> tuple[int, dict[int, np.ndarray]]:
    """Return the first written frame's stamp and berth's detections in it, by tag id."""
    from tags.detect import TagDetector
    from tags.layout import load_tag_layout
    from tools.replay.inputs import camera_for_bag

    first_stamp = min(_detections(first_run / "estimate.mcap"))
    source = BagSource(DOCKING, kinds=[TopicKind.IMAGE, TopicKind.CAMERA_INFO])
    camera, _ = camera_for_bag(source, DOCKING)
    frame = next(item.record for item in source.records(only=(TopicKind.IMAGE,))
                 if item.stamp_ns == first_stamp)
    assert isinstance(frame, ImageFrame)
    # The replay's first detection runs unsteered (no estimate yet), as this one does.
    detector = TagDetector(camera, load_tag_layout(DATASET / "world.yaml"))
    image = decode_image(frame, grayscale=True)
    found = {o.tag_id: o.corners_px for o in detector.detect(image, first_stamp)}
    assert found
    return first_stamp, found


def test_estimate_mcap_detections_read_back_as_the_detector_found_them(
        first_run: Path, first_frame: tuple[int, dict[int, np.ndarray]]) -> None:
    stamp_ns, found = first_frame
    read = _corners_by_id(_detections(first_run / "estimate.mcap")[stamp_ns])
    assert set(read) == set(found)
    for tag_id, corners in found.items():
        np.testing.assert_allclose(read[tag_id], corners, rtol=0, atol=1e-6)


def test_estimate_mcap_stores_corners_the_way_apriltag_ros_publishes_them(
        first_run: Path, first_frame: tuple[int, dict[int, np.ndarray]]) -> None:
    stamp_ns, found = first_frame
    with AnyReader([first_run / "estimate.mcap"]) as reader:
        connections = [c for c in reader.connections if c.topic == TOPIC]
        connection, _, raw = next(reader.messages(connections=connections))
        msg = reader.deserialize(raw, connection.msgtype)
    assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == stamp_ns
    assert {tag.id for tag in msg.apriltags} == set(found)
    for tag in msg.apriltags:
        on_disk = np.array([[p.x, p.y] for p in tag.corners])
        # apriltag_ros: BL, BR, TR, TL, pixel centres at +0.5 px (AprilRobotics), so that
        # TagSLAM and other apriltag_msgs readers take berth's output as they take theirs.
        np.testing.assert_allclose(on_disk, found[tag.id][::-1] + 0.5, rtol=0, atol=1e-6)


def test_replaying_estimate_mcap_gives_the_run_the_observations_it_was_written_from(
        first_run: Path, second_run: Path) -> None:
    first = _detections(first_run / "estimate.mcap")
    second = _detections(second_run / "estimate.mcap")
    assert len(first) >= 10
    assert sorted(second) == sorted(first)
    worst_px = 0.0
    for stamp_ns, detections in first.items():
        a, b = _corners_by_id(detections), _corners_by_id(second[stamp_ns])
        assert set(a) == set(b), stamp_ns
        for tag_id in a:
            worst_px = max(worst_px, float(np.max(np.abs(a[tag_id] - b[tag_id]))))
    assert worst_px < 1e-6
    metrics = json.loads((second_run / "metrics.json").read_text())
    assert metrics["detections"] == "precomputed"
    assert metrics["tag_observations"] == sum(len(d.corners) for d in first.values())
