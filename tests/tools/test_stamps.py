"""Header stamps versus bag time: choose one, be told when they disagree, and get a hint.

tagslam_test's test_1 had its detections re-recorded, so its bag time runs ~89,546 s after
the header stamps; test_16's real detections are re-recorded the same way here.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from slam.trajectory import Trajectory, write_tum
from tags.types import TagDetections
from tools.bags import BagSource, BagWriter, StampSource, TopicKind
from tools.cli.main import main as berth

SHIFT_NS = 89_546 * 1_000_000_000


@pytest.fixture(scope="module")
def rerecorded(realdata: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[int]]:
    """Return test_16's detections written with bag time 89,546 s after the headers."""
    source = BagSource(realdata / "tagslam_test" / "test_16" / "tag_detections.bag",
                       kinds=[TopicKind.TAGS])
    path = tmp_path_factory.mktemp("stamps") / "rerecorded.mcap"
    headers = []
    with BagWriter(path) as writer:
        for item in list(source)[:40]:
            assert isinstance(item.record, TagDetections)
            headers.append(item.stamp_ns)
            writer.write_apriltag_detections("/tags", item.record,
                                             bag_time_ns=item.stamp_ns + SHIFT_NS)
    return path, headers


def test_header_stamps_order_a_rerecorded_bag_and_every_skewed_message_is_counted(
        rerecorded: tuple[Path, list[int]]) -> None:
    path, headers = rerecorded
    source = BagSource(path, kinds=[TopicKind.TAGS], stamp_source=StampSource.HEADER,
                       stamp_skew_warn_s=1.0)
    assert [item.stamp_ns for item in source] == headers
    assert source.stats["stamp_skew:/tags"] == len(headers)


def test_bag_stamps_follow_the_recorder_and_still_count_the_skew(
        rerecorded: tuple[Path, list[int]]) -> None:
    path, headers = rerecorded
    source = BagSource(path, kinds=[TopicKind.TAGS], stamp_source=StampSource.BAG,
                       stamp_skew_warn_s=1.0)
    assert [item.stamp_ns for item in source] == [h + SHIFT_NS for h in headers]
    assert source.stats["stamp_skew:/tags"] == len(headers)


def test_agreeing_clocks_count_no_skew(realdata: Path) -> None:
    source = BagSource(realdata / "tagslam_test" / "test_16" / "tag_detections.bag",
                       kinds=[TopicKind.TAGS], stamp_skew_warn_s=1.0)
    assert sum(1 for _ in source) == 297
    assert not any(key.startswith("stamp_skew:") for key in source.stats)


def _reference(realdata: Path) -> Trajectory:
    source = BagSource(realdata / "tagslam_test" / "test_16" / "reference.bag",
                       kinds=[TopicKind.ESTIMATE])
    stamps, poses = [], []
    for item in source:
        stamps.append(item.stamp_ns)
        poses.append(item.record.T_map_base)  # type: ignore[union-attr]
    return Trajectory.from_poses(stamps, poses)


def test_evaluate_suggests_the_offset_when_equal_length_ranges_miss_each_other(
        realdata: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    reference = _reference(realdata)
    truth, estimate = tmp_path / "truth.tum", tmp_path / "estimate.tum"
    write_tum(truth, reference)
    write_tum(estimate, Trajectory(reference.stamps_ns + SHIFT_NS, reference.positions_xyz,
                                   reference.orientations_quat_xyzw))
    assert berth(["evaluate", str(estimate), "--truth", str(truth)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("berth: error: ")
    assert "--t-offset -89546.000" in err
    assert berth(["evaluate", str(estimate), "--truth", str(truth), "--t-offset", "-89546",
                  "--json"]) == 0
    assert '"matched_poses": 297' in capsys.readouterr().out


def test_evaluate_gives_no_offset_hint_when_the_lengths_differ(
        realdata: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    reference = _reference(realdata)
    half = len(reference) // 3
    truth, estimate = tmp_path / "truth.tum", tmp_path / "estimate.tum"
    write_tum(truth, reference)
    write_tum(estimate, Trajectory(reference.stamps_ns[:half] + SHIFT_NS,
                                   reference.positions_xyz[:half],
                                   reference.orientations_quat_xyzw[:half]))
    assert berth(["evaluate", str(estimate), "--truth", str(truth)]) == 1
    err = capsys.readouterr().err
    assert "no estimate pose lies within the reference" in err
    assert "try --t-offset" not in err
