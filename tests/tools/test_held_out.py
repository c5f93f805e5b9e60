"""Held-out truth scoring in `berth replay`: gaps of the smoother lag, scoring only held-out
segments, smoother mode refused, and fused truth at a held-out stamp detected."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import slam.keyframes
from slam import EstimatorConfig, Mode
from slam.metrics import held_out_mask
from tools.cli.main import main as berth
from tools.errors import ToolError
from tools.replay.held_out import (
    check_no_truth_fused_near,
    excluded_intervals_ns,
    held_out_intervals_ns,
)
from tools.replay.run import DetectionSource, ReplayConfig, replay

DOCKING = Path(__file__).resolve().parents[2] / "datasets" / "pool_docking" / "run.bag"
S = 1_000_000_000


def test_held_out_intervals_leave_the_lag_on_both_sides_of_every_fused_segment() -> None:
    # Fused [0, 10), held out [10, 20), fused [20, 30), held out [30, 35]: lag 3 s.
    scored = held_out_intervals_ns(0, 35 * S, 10.0, 3.0)
    assert scored == [(13 * S, 17 * S), (33 * S, 35 * S)]
    excluded = excluded_intervals_ns(scored, 0, 40 * S)
    assert excluded == [(0, 13 * S - 1), (17 * S + 1, 33 * S - 1), (35 * S + 1, 40 * S)]
    stamps = np.arange(0, 40 * S, S // 10)
    kept = stamps[held_out_mask(stamps, excluded)]
    assert kept.min() == 13 * S and kept.max() == 35 * S
    assert not np.any((kept > 17 * S) & (kept < 33 * S))
    with pytest.raises(ToolError, match="twice the smoother lag"):
        held_out_intervals_ns(0, 35 * S, 6.0, 3.0)


def test_truth_fused_inside_or_within_the_lag_of_a_held_out_interval_is_an_error() -> None:
    scored = [(13 * S, 17 * S)]
    check_no_truth_fused_near([0, 9 * S, 10 * S - 1, 20 * S], scored, 3.0)  # fused segments
    for stamp in (15 * S, 10 * S + 1, 19 * S):
        with pytest.raises(ToolError, match="truth was fused at"):
            check_no_truth_fused_near([0, stamp], scored, 3.0)


def test_a_run_that_fuses_truth_is_scored_only_inside_the_held_out_segments() -> None:
    result = replay(ReplayConfig(bags=(DOCKING,), estimators=("fg", "pnp"),
                                 detections=DetectionSource.PRECOMPUTED, max_duration_s=25.0,
                                 fuse_truth_segments_s=10.0, progress=False))
    fg, pnp = (run.metrics for run in result.runs)
    lag_s = EstimatorConfig.lag_s
    # Held out [10, 20) s less the 3 s lag a side: 4 s of 25, for both estimators alike.
    assert fg["held_out_poses"] == fg["matched_poses"] == pnp["matched_poses"]
    assert 0.12 * len(result.runs[1].trajectory) < fg["matched_poses"] \
        < 0.2 * len(result.runs[1].trajectory)
    assert fg["ape_translation_m"]["rmse"] < 0.02
    # Every scored stamp is at least the lag away from every stamp where truth was fused.
    fused = np.array(fg["fused_intervals_ns"])
    stamps = result.runs[0].trajectory.stamps_ns
    scored = stamps[held_out_mask(stamps, [tuple(i) for i in fused])]
    assert len(scored) == fg["matched_poses"]
    first = int(stamps[0])
    fused_segment = ((scored - first) * 1e-9 // 10.0) % 2 == 0
    assert not fused_segment.any()
    distance_s = np.minimum((scored - first) * 1e-9 % 10.0, 10.0 - (scored - first) * 1e-9 % 10.0)
    assert distance_s.min() >= lag_s - 0.1


def test_truth_fused_at_a_held_out_stamp_is_detected(monkeypatch: pytest.MonkeyPatch) -> None:
    # The planted bug: the estimator fuses truth in the held-out segments too.
    monkeypatch.setattr(slam.keyframes, "truth_fused_at", lambda *_: True)
    with pytest.raises(ToolError, match="truth was fused at"):
        replay(ReplayConfig(bags=(DOCKING,), estimators=("fg",),
                            detections=DetectionSource.PRECOMPUTED, max_duration_s=16.0,
                            fuse_truth_segments_s=10.0, progress=False))


def test_held_out_scoring_is_refused_in_smoother_mode(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ToolError, match="smoother mode"):
        replay(ReplayConfig(bags=(DOCKING,), mode=Mode.SMOOTHER, fuse_truth_segments_s=10.0,
                            progress=False))
    assert berth(["replay", str(DOCKING), "--mode", "smoother", "--fuse-truth-segments",
                  "10"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("berth: error:") and "smoother" in err[0]
