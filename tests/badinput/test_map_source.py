"""`berth map` on berth's own run surveys from the images, not the ar_track_alvar poses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from planning.world import load_world
from tests.badinput.conftest import RUN_DIR, assert_one_error, run_berth, short_bag
from tools.cli.main import main as berth


def test_map_of_the_embedded_run_surveys_from_the_images_and_says_so(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The clip has /ar_pose_marker (alvar poses) and the images, like the whole run.
    bag = short_bag(tmp_path / "clip.bag", duration_s=4.0)
    out = tmp_path / "surveyed.yaml"
    code = berth(
        ["map", str(bag), "--anchor-tags", "9", "10", "--world", str(RUN_DIR / "world.yaml"),
         "--out", str(out), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0
    assert summary["source"] == "images (/csi_cam_0/image_raw/compressed)"
    assert len(summary["surveyed"]) >= 6
    known = load_world(RUN_DIR / "world.yaml").tags
    surveyed = load_world(out).tags
    errors_m = [float(np.linalg.norm(surveyed.tags[i].T_map_tag.translation()
                                     - known.tags[i].T_map_tag.translation()))
                for i in summary["surveyed"]]
    # Seen for 4 s only: most tags land within a few cm of the pool's surveyed layout.
    assert float(np.median(errors_m)) < 0.05, errors_m


def test_map_of_a_bag_with_only_alvar_poses_says_it_has_nothing_to_survey(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = short_bag(tmp_path / "alvar.bag", duration_s=0.5,
                    drop_topics=("/csi_cam_0/image_raw/compressed",))
    out = tmp_path / "surveyed.yaml"
    code, lines = run_berth(["map", str(bag), "--anchor-tags", "9", "10", "--out", str(out)],
                            capsys)
    assert_one_error(code, lines, str(bag), "/ar_pose_marker", "no corners")
    assert not out.exists()
