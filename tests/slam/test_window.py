"""Bounded memory: a long live run keeps a window of the estimator's past, not all of it.

Structural checks (lengths after many more updates than the window holds), not RSS:
they fail on the first unbounded append, whatever the allocator does.
"""

from __future__ import annotations

import numpy as np
import pytest

from slam import EstimatorConfig, EstimatorHistory, RejectReason, UpdateReport, make_estimator
from slam.runner import feed_run
from slam.synthetic import SyntheticConfig, SyntheticRun, make_run
from slam.window import factor_slots

_WINDOW = 20
_LAG_S = 1.0


@pytest.fixture(scope="module")
def long_run(layout, camera, rig) -> SyntheticRun:
    # 150 frames: 7.5 windows and 10 smoother lags (development seed).
    return make_run(layout, camera, rig, SyntheticConfig(duration_s=10.0, seed=7, imu_hz=100.0))


@pytest.fixture(scope="module")
def windowed(layout, camera, rig, long_run):
    config = EstimatorConfig(layout=layout, camera=camera, rig=rig, lag_s=_LAG_S,
                             history_frames=_WINDOW, rebuild_every_frames=50)
    estimator = make_estimator("fg", config)
    slots = []
    for stamp_ns, event in long_run.events():
        if isinstance(event, tuple):
            estimator.add_tags(stamp_ns, event)
            smoother = estimator._smoother
            slots.append((factor_slots(smoother), int(smoother.getFactors().nrFactors())))
        else:
            estimator.add_imu(event)
    return estimator, slots


def test_history_keeps_a_window_but_totals_cover_the_run() -> None:
    history = EstimatorHistory(maxlen=_WINDOW)
    for i in range(10 * _WINDOW):
        history.append(UpdateReport(i, 1.0, 2, ((RejectReason.MAHALANOBIS, 1),), lost=i % 2 == 0,
                                    reinitialised=i == 3))
    assert len(history) == _WINDOW and list(history)[-1].stamp_ns == 10 * _WINDOW - 1
    assert history.frames == 10 * _WINDOW
    assert history.accepted_total() == 2 * 10 * _WINDOW
    assert history.rejected_counts() == {"mahalanobis": 10 * _WINDOW}
    assert history.lost_fraction() == 0.5
    assert history.reinitialisation_stamps_ns() == [3]


def test_a_long_run_keeps_only_the_window_of_reports_and_poses(windowed, long_run) -> None:
    estimator, _ = windowed
    assert len(long_run.frames) > 7 * _WINDOW
    assert len(estimator.history) == _WINDOW
    assert estimator.history.frames == len(long_run.frames)
    trajectory = estimator.finish()
    assert len(trajectory) == _WINDOW
    assert trajectory.stamps_ns[-1] == long_run.frames[-1][0]


def test_corner_landmark_bookkeeping_is_a_window(windowed, long_run) -> None:
    estimator, _ = windowed
    landmarks = len(estimator._corner_landmarks)
    corners_seen = 4 * sum(len(obs) for _, obs in long_run.frames)
    # Keys alive within one lag, plus up to one lag not yet pruned (pruned once a lag).
    frames_kept = int(2 * _LAG_S * 15.0) + 2
    most_tags = max(len(obs) for _, obs in long_run.frames)
    assert landmarks <= 4 * most_tags * frames_kept
    assert corners_seen > 3 * 4 * most_tags * frames_kept  # the bound is not the whole run


def test_smoother_factor_slots_stay_bounded_with_rebuilds(windowed) -> None:
    _, slots = windowed
    # iSAM2 leaves a slot per removed factor: without rebuilds the count only grows.
    # Every 50th keyframe (k = 50, 100) the rebuild leaves only live factors.
    assert all(slots[k][0] == slots[k][1] for k in (50, 100))
    grown = np.array([s for s, _ in slots])
    assert grown.max() < 0.5 * np.diff(grown).clip(min=0).sum()


def test_a_windowed_estimator_tracks_as_well_as_an_unbounded_one(layout, camera, rig,
                                                                 long_run, windowed) -> None:
    estimator, _ = windowed
    config = EstimatorConfig(layout=layout, camera=camera, rig=rig, lag_s=_LAG_S,
                             rebuild_every_frames=None)
    full = feed_run(make_estimator("fg", config), long_run)
    windowed_poses = estimator.finish()
    tail = full.positions_xyz[-_WINDOW:]
    assert np.max(np.linalg.norm(windowed_poses.positions_xyz - tail, axis=1)) < 0.005
