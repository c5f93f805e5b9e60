"""`berth plan`: writes the path CSV and plot, and fails with one line at (0, 2.5)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from planning.path import load_path_csv
from tools.cli import main as berth
from tools.cli import plan


def test_plan_writes_a_csv_that_ends_at_the_dock_and_a_png(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    csv, png = tmp_path / "path.csv", tmp_path / "path.png"
    code = plan.main(["--start", "1.5,1.0,3.14", "--out", str(csv), "--plot", str(png),
                      "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    path = load_path_csv(csv)
    assert summary["samples"] == len(path)
    assert summary["length_m"] == pytest.approx(path.length_m, abs=1e-3)
    assert (path.x_m[-1], path.y_m[-1]) == (0.0, 0.0)
    assert abs(abs(path.heading_rad[-1]) - math.pi) < 1e-5
    assert np.hypot(path.x_m[0] - 1.5, path.y_m[0] - 1.0) < 1e-6
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plan_from_the_local_minimum_prints_one_error_line_and_exits_1(
        capsys: pytest.CaptureFixture[str]) -> None:
    code = berth.main(["plan", "--start", "0,2.5,-1.57"])
    err = capsys.readouterr().err
    assert code == 1
    assert err.startswith("berth: error: APF planner stuck in a local minimum at (0.000, 1.0")
    assert err.count("\n") == 1


def test_plan_rejects_a_malformed_start(capsys: pytest.CaptureFixture[str]) -> None:
    assert berth.main(["plan", "--start", "1.0,2.0"]) == 1
    assert "--start: expected 3 numbers" in capsys.readouterr().err


def test_plan_help_shows_an_example(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        plan.main(["--help"])
    assert "berth plan --start" in capsys.readouterr().out
