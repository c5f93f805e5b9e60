"""`berth dock-sim`: the TUM trajectory, the metrics file and the plot it writes."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from slam.trajectory import read_tum
from tools.cli import dock_sim
from tools.cli import main as berth


def test_dock_sim_writes_a_docked_trajectory_metrics_and_plot(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    code = berth.main(["dock-sim", "--start", "1.5,1.0,-1.87", "--out", str(out), "--json"])
    assert code == 0
    printed = json.loads(capsys.readouterr().out)
    metrics = json.loads((out / "metrics.json").read_text())
    assert printed == metrics
    assert metrics["docked"] is True
    assert metrics["gains"] == [0.5, 20.0, 5.0]
    for key in ("cross_track_rmse_m", "cross_track_max_m", "final_position_error_m",
                "final_heading_error_deg", "duration_s"):
        assert isinstance(metrics[key], float)
    trajectory = read_tum(out / "trajectory.tum")
    assert trajectory.positions_xyz[0] == pytest.approx([1.5, 1.0, 0.0])
    last = trajectory.positions_xyz[-1]
    assert math.hypot(last[0], last[1]) == pytest.approx(metrics["final_position_error_m"],
                                                         abs=1e-6)
    assert trajectory.duration_s == pytest.approx(metrics["duration_s"], abs=1e-6)
    qz, qw = trajectory.orientations_quat_xyzw[-1, 2:]
    heading_error = abs(math.remainder(2 * math.atan2(qz, qw) - math.pi, 2 * math.pi))
    assert math.degrees(heading_error) == pytest.approx(metrics["final_heading_error_deg"],
                                                        abs=1e-4)
    assert np.all(np.diff(trajectory.stamps_ns) == 5_000_000)
    assert (out / "dock_sim.png").read_bytes()[:4] == b"\x89PNG"


def test_dock_sim_from_the_local_minimum_fails_with_exit_1(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]
                                                           ) -> None:
    code = berth.main(["dock-sim", "--start", "0,2.5,0", "--out", str(tmp_path / "x")])
    assert code == 1
    assert "local minimum" in capsys.readouterr().err
    assert not (tmp_path / "x" / "metrics.json").exists()


def test_dock_sim_with_forward_angle_and_wind_reports_its_gains(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = dock_sim.main(["--start", "1.0,0.0,3.14", "--controller", "forward-angle",
                          "--gains", "0.4,0.2", "--wind", "0.05", "--duration", "5",
                          "--out", str(tmp_path), "--json"])
    assert code == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["controller"] == "forward-angle" and metrics["gains"] == [0.4, 0.2]
    assert metrics["wind_mps"] == 0.05


def test_dock_sim_rejects_wrong_gain_counts(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    code = berth.main(["dock-sim", "--start", "1,0,3.14", "--gains", "1,2",
                       "--out", str(tmp_path)])
    assert code == 1
    assert "3 gains" in capsys.readouterr().err
