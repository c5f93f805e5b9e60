"""Smoke tests of the tags verbs: `berth detect`, `berth calibrate`, `berth bench`."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from tests.tags.conftest import PHOTOS
from tools.cli.main import main as berth


def test_detect_prints_one_json_object_with_the_rendered_tags(
        tmp_path, capsys, fisheye_scenes) -> None:
    image, truth, _ = fisheye_scenes[0]
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), image)
    # The default world knows ids 0..14; use --no-world so every rendered id counts.
    code = berth(["detect", str(path), "--no-world", "--size", "0.12", "--json",
                  "--draw", str(tmp_path / "drawn")])
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    found = {t["id"] for t in result["detections"][0]["tags"]}
    big = {k for k, c in truth.items()
           if np.min(np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1)) >= 20}
    assert big <= found <= set(truth)
    assert (tmp_path / "drawn" / "frame_tags.png").is_file()


def test_detect_reports_an_unreadable_image_as_one_line_and_exit_code_1(
        tmp_path, capsys) -> None:
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"\x00\x01")
    assert berth(["detect", str(bad)]) == 1
    assert "broken.jpg" in capsys.readouterr().err


@pytest.mark.skipif(not (PHOTOS / "calibration").is_dir(), reason="realdata not present")
def test_calibrate_writes_camera_yaml_and_coverage_and_prints_json(tmp_path, capsys) -> None:
    from tags.camera_yaml import load_camera_info

    images = sorted(str(p) for p in (PHOTOS / "calibration").glob("IMG_*.JPG"))
    out = tmp_path / "camera.yaml"
    code = berth(["calibrate", *images, "--board", "7x5", "--square", "0.03",
                  "--out", str(out), "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert abs(summary["fx"] - 765.00) / 765.00 < 0.01
    assert summary["views_used"] == 17
    info = load_camera_info(out)
    assert info.distortion_model == "plumb_bob" and info.width == 816
    assert (tmp_path / "camera_coverage.png").is_file()


def test_bench_lists_its_benchmarks_and_refuses_unknown_ones(capsys) -> None:
    assert berth(["bench", "--help"]) == 0
    assert "tags" in capsys.readouterr().out
    # A usage error is a user error like any other: one line, exit 1.
    assert berth(["bench", "nonsense"]) == 1
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("berth: error: bench:") and "nonsense" in err[0]
