"""Relocalization of pose-only frames: a run of disagreeing frames that began without a
leap of the frames' own pose, or that no tag's centre ties to the prediction (no mirror
witness), is the estimate's error, not a bundle jump (dev seeds)."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from pathlib import Path

import gtsam
import numpy as np
import pytest

from slam import frame_tags
from slam.relocalize import RelocalizationMonitor, RelocalizationSettings

from .alvar_runs import errors_between_m, reinitialised_s, replay_fg, simulate_alvar

_FRAME_NS = 200_000_000  # 5 Hz, ar_track_alvar's rate in tools.sim


def _pose(x_m: float) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(), np.array([x_m, 0.0, 0.0]))


def _first_reinit_s(monitor: RelocalizationMonitor, run_x_m: float,
                    clean_x_m: float | None, clean_age_frames: int = 1,
                    witnessed: Callable[[int], bool] | None = None) -> float | None:
    """Feed a clean frame (if any), then a run of disagreeing pose-only frames at run_x_m."""
    t_ns = 0
    if clean_x_m is not None:
        hint = np.array([clean_x_m, 0.0, 0.0])
        monitor.observe(t_ns, None, True, lambda: hint, clean=True)
        for _ in range(clean_age_frames - 1):
            t_ns += _FRAME_NS
            monitor.observe(t_ns, None, True, None, clean=False)
    start_ns = t_ns + _FRAME_NS
    for i in range(60):
        t_ns = start_ns + i * _FRAME_NS
        if monitor.observe(t_ns, _pose(run_x_m), True, lambda: np.array([run_x_m, 0.0, 0.0]),
                           witnessed=None if witnessed is None else partial(witnessed, i)):
            return (t_ns - start_ns) * 1e-9
    return None


@pytest.mark.parametrize(("clean_x_m", "age_frames", "expect_short"), [
    (1.03, 1, True),     # the run starts where the last clean frame put the boat
    (1.30, 1, False),    # a 30 cm leap: a jump's onset
    (None, 1, False),    # no clean frame at all
    (1.03, 8, False),    # the clean frame is 1.6 s old: says nothing any more
])
def test_the_pose_only_window_is_short_only_for_a_run_without_an_onset(
        clean_x_m: float | None, age_frames: int, expect_short: bool) -> None:
    settings = RelocalizationSettings(after_s=0.4, pose_only_after_s=6.0)
    reinit_s = _first_reinit_s(RelocalizationMonitor(settings), 1.0, clean_x_m, age_frames)
    assert reinit_s is not None
    if expect_short:
        assert reinit_s < 1.0
    else:
        assert reinit_s >= 6.0


def test_a_frame_that_was_gated_is_not_a_clean_reference() -> None:
    monitor = RelocalizationMonitor(RelocalizationSettings())
    monitor.observe(0, None, True, lambda: np.array([1.03, 0.0, 0.0]), clean=False)
    reinit_s = _first_reinit_s(monitor, 1.0, None)
    assert reinit_s is not None and reinit_s >= 6.0


@pytest.mark.parametrize(("witnessed", "expect_short"), [
    (lambda i: True, False),         # a mirror of the prediction: wait the jump out
    (lambda i: False, True),         # no tag where the prediction puts it
    (lambda i: i % 3 > 0, False),    # a witness lost now and then is not the end of it
    (lambda i: i < 10, True),        # witnessed, then not: the short window from then
])
def test_the_pose_only_window_is_short_for_frames_without_a_mirror_witness(
        witnessed: Callable[[int], bool], expect_short: bool) -> None:
    settings = RelocalizationSettings(after_s=0.4, pose_only_after_s=6.0)
    reinit_s = _first_reinit_s(RelocalizationMonitor(settings), 1.0, None,
                               witnessed=witnessed)
    assert reinit_s is not None
    if expect_short:
        # 4 unwitnessed frames spanning 0.4 s at 5 Hz: the fourth's 0.6 s after the first
        assert reinit_s <= (10 * 0.2 if witnessed(0) else 0.0) + 0.6 + 1e-9
    else:
        assert reinit_s >= 6.0


@pytest.fixture(scope="module")
def drift_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Development seed 64 starts inside a bundle jump; from 7 s fg, its bias corrupted by
    # the jump, drifts off clean frames, rejects them, and keeps only one far tag.
    return simulate_alvar(tmp_path_factory.mktemp("drift"), seed=64, duration_s=14.0)


def test_fg_drifting_off_clean_frames_relocalises_within_a_second(drift_run: Path) -> None:
    run = replay_fg(drift_run)
    # The drift's first rejected frame is at 7.2 s; the 6 s pose-only window would wait
    # until 13 s (23 cm off by then).
    assert any(7.2 <= s <= 8.2 for s in reinitialised_s(run, drift_run))
    assert errors_between_m(run, drift_run, 8.0, 13.0).max() < 0.10


@pytest.fixture(scope="module")
def dragged_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Development seed 21: a bundle jump from 7 s drags fg about 40 cm (its velocity
    # with it) once the jumped camera's other tags are let in (the test turns off what
    # keeps them out); the jump ends at 8.5 s, and every clean frame after it is off
    # the prediction by the same 40-100 cm, no tag's centre where the prediction puts it.
    return simulate_alvar(tmp_path_factory.mktemp("dragged"), seed=21, duration_s=14.0)


def test_clean_frames_without_a_mirror_witness_relocalise_fg_within_a_second(
        dragged_run: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(frame_tags, "_hold_out_the_jumped_camera", lambda tally: None)
    run = replay_fg(dragged_run)
    # Waiting out the 6 s pose-only window held fg off until 11.4 s, 1 m off by then.
    assert any(8.6 <= s <= 9.6 for s in reinitialised_s(run, dragged_run))
    assert errors_between_m(run, dragged_run, 10.0, 13.0).max() < 0.10
