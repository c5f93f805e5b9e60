"""Pinned corner landmarks leave the smoother early (`corner_landmark_window_s`) without
changing the estimate: their factors live on as a marginal on the frame's pose."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from slam import EstimatorConfig, make_estimator
from slam.runner import feed_run
from slam.synthetic import SyntheticConfig, make_run
from slam.trajectory import Trajectory

_CAMERA_HZ = 15.0


def _landmarks_in_smoother(estimator: object) -> int:
    keys = estimator._smoother.timestamps()  # type: ignore[attr-defined]
    return sum(1 for key in keys if chr(gtsam.Symbol(key).chr()) == "l")


@pytest.fixture(scope="module")
def runs(layout, camera, rig) -> dict[float | None, tuple[Trajectory, int, int]]:
    # 5 s at 15 Hz with corner factors (development seed): the window holds 3 s.
    run = make_run(layout, camera, rig,
                   SyntheticConfig(duration_s=5.0, seed=7, camera_hz=_CAMERA_HZ))
    base = EstimatorConfig(layout=layout, camera=camera, rig=rig)
    out = {}
    for window_s in (None, base.corner_landmark_window_s):
        estimator = make_estimator("fg", replace(base, corner_landmark_window_s=window_s))
        trajectory = feed_run(estimator, run)
        tags = max(len(obs) for _, obs in run.frames)
        out[window_s] = (trajectory, _landmarks_in_smoother(estimator), tags)
    return out


def test_early_marginalized_landmarks_give_the_same_estimate(runs) -> None:
    window_s = EstimatorConfig.corner_landmark_window_s
    assert window_s is not None
    full, early = runs[None][0], runs[window_s][0]
    assert list(full.stamps_ns) == list(early.stamps_ns)
    worst_m = max(float(np.linalg.norm(full.pose(i).translation() - early.pose(i).translation()))
                  for i in range(len(full.stamps_ns)))
    worst_rad = max(float(np.linalg.norm(gtsam.Rot3.Logmap(
        full.pose(i).rotation().between(early.pose(i).rotation()))))
        for i in range(len(full.stamps_ns)))
    # Same linear information, only held as a marginal: a micrometre, a microradian.
    assert worst_m < 1e-6 and worst_rad < 1e-6


def test_the_smoother_holds_only_the_landmark_window(runs) -> None:
    window_s = EstimatorConfig.corner_landmark_window_s
    assert window_s is not None
    _, kept_full, tags = runs[None]
    _, kept_early, _ = runs[window_s]
    # Frames whose landmarks may still be in: the window plus the frame being added.
    frames = int(window_s * _CAMERA_HZ) + 2
    assert kept_early <= frames * 4 * tags
    # Kept the whole 3 s lag they would be ~45 frames' worth (the check can tell).
    assert kept_full > 3 * frames * 4 * tags
