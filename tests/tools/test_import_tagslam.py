"""Real tagslam_test recordings through the CLI alone: berth import, berth map, berth replay.

TagSLAM's reference is its own estimate from the same detections (a peer, not truth);
berth's camera-only fg must agree with it within 5 mm RMS, without alignment.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from slam.trajectory import read_tum
from tags.layout import load_tag_layout
from tools.cli.main import main as berth

DATA = Path(__file__).resolve().parents[3] / "shared" / "realdata" / "tagslam_test"

pytestmark = pytest.mark.skipif(not (DATA / "test_16").exists(), reason="no tagslam_test data")


def _replay_fg(example: str, out: Path, capsys: pytest.CaptureFixture[str]) -> dict:
    capsys.readouterr()
    assert berth(["replay", str(DATA / example / "tag_detections.bag"),
                  "--world", str(out / "world.yaml"), "--camera", str(out / "camera.yaml"),
                  "--boat", str(out / "boat.yaml"), "--truth", str(out / "truth.tum"),
                  "--no-imu", "--platform", "free", "--no-mcap", "--json"]) == 0
    return dict(json.loads(capsys.readouterr().out))


def _import(example: str, out: Path, capsys: pytest.CaptureFixture[str]) -> dict:
    assert berth(["import", "tagslam", str(DATA / example), "--out", str(out), "--json"]) == 0
    return dict(json.loads(capsys.readouterr().out))


# slow: ~25 s under load; tests/slam/test_tagslam_real.py covers test_16 in the fast run
@pytest.mark.slow
@pytest.mark.parametrize("example", ["test_16", "test_17"])
def test_a_moving_camera_agrees_with_tagslam_within_5_mm_through_the_cli(
        example: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    summary = _import(example, tmp_path, capsys)
    assert summary["frame"] == "world" and summary["known_tags"] == [2]
    assert summary["survey_needed"]
    world = (tmp_path / "world.yaml").read_text()
    assert "pool" not in world and "dock" not in world
    assert berth(["map", str(DATA / example / "tag_detections.bag"), "--anchor-tags", "2",
                  "--world", str(tmp_path / "world.yaml"), "--camera",
                  str(tmp_path / "camera.yaml"), "--out", str(tmp_path / "world.yaml"),
                  "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["surveyed"]) >= 2
    metrics = _replay_fg(example, tmp_path, capsys)
    assert metrics["matched_poses"] > 0.95 * summary["reference_poses"]
    assert metrics["ape_translation_m"]["rmse"] < 0.005
    assert metrics["ape_translation_m"]["max"] < 0.02


def test_a_static_camera_and_moving_board_agree_with_tagslam_within_5_mm(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    summary = _import("test_23", tmp_path, capsys)
    assert summary["frame"] == "board:tag_board" and not summary["survey_needed"]
    layout = load_tag_layout(tmp_path / "world.yaml")
    centres = np.array([spec.T_map_tag.translation() for spec in layout])
    # 3 x 3 board of 0.049 m tags, 0.5 tag spacing: 0.0735 m pitch, centred on the board
    np.testing.assert_allclose(np.unique(centres[:, 0].round(6)), [-0.0735, 0.0, 0.0735])
    metrics = _replay_fg("test_23", tmp_path, capsys)
    assert metrics["matched_poses"] > 0.95 * summary["reference_poses"]
    assert metrics["ape_translation_m"]["rmse"] < 0.005
    # the rig does not move in TagSLAM's world: the reference in the board frame is
    # T_world_board^-1 T_world_rig, and berth's estimate must be that one
    reference = read_tum(tmp_path / "truth.tum")
    assert np.ptp(np.asarray([reference.pose(i).translation()
                              for i in range(len(reference))]), axis=0).max() > 0.1


def test_importing_a_folder_that_is_not_tagslam_is_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "tagslam.yaml").write_text("bodies: 3\n")
    assert berth(["import", "tagslam", str(tmp_path), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("berth: error:") and err.count("\n") == 1


def test_on_the_hand_held_run_fg_does_not_lose_to_the_per_frame_pnp(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # test_16's camera is hand-held and jerky: a tight identity-mean motion prior made fg
    # lag it (2.1 mm against pnp's 1.1 mm at random_walk_sigma_mps = 2).
    summary = _import("test_16", tmp_path, capsys)
    assert berth(["map", str(DATA / "test_16" / "tag_detections.bag"), "--anchor-tags",
                  *map(str, summary["known_tags"]), "--world", str(tmp_path / "world.yaml"),
                  "--camera", str(tmp_path / "camera.yaml"), "--out",
                  str(tmp_path / "world.yaml"), "--json"]) == 0
    capsys.readouterr()
    assert berth(["replay", str(DATA / "test_16" / "tag_detections.bag"),
                  "--world", str(tmp_path / "world.yaml"),
                  "--camera", str(tmp_path / "camera.yaml"), "--boat", str(tmp_path / "boat.yaml"),
                  "--truth", str(tmp_path / "truth.tum"), "--estimator", "fg,pnp", "--no-imu",
                  "--platform", "free", "--no-mcap", "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["fg"]["ape_translation_m"]["rmse"] <= \
        1.1 * metrics["pnp"]["ape_translation_m"]["rmse"]
