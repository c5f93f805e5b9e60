"""When a keyframe counts as seen: weak aids must not hide IMU dead reckoning (`lost`)."""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
import pytest

from slam.bundle_jump import PoseTag
from slam.pose_tags import FrameTally, seen_by_tags
from tags.types import TagObservation
from tools.replay.run import DetectionSource, ReplayConfig, replay

from .alvar_runs import simulate_alvar


def _pose_tag(sigma_m: float) -> PoseTag:
    observation = TagObservation(stamp_ns=0, tag_id=0, corners_px=np.zeros((4, 2)),
                                 size_m=0.08, solutions=(), corners_measured=False)
    return PoseTag(observation, gtsam.Pose3(), None, np.zeros(6),
                   np.array([0.09] * 3 + [sigma_m] * 3))


def test_a_lone_loose_pose_only_tag_is_not_seen_but_corners_or_two_tags_are() -> None:
    assert not seen_by_tags(FrameTally(), 0.1)
    assert not seen_by_tags(FrameTally(accepted=1, pose_only=[_pose_tag(0.17)]), 0.1)
    assert seen_by_tags(FrameTally(accepted=1, pose_only=[_pose_tag(0.05)]), 0.1)
    assert seen_by_tags(FrameTally(accepted=2, pose_only=[_pose_tag(0.17)] * 2), 0.1)
    # A corner tag (accepted but not on the pose path) pins the frame.
    assert seen_by_tags(FrameTally(accepted=2, pose_only=[_pose_tag(0.17)]), 0.1)


@pytest.fixture(scope="module")
def bundle_jump_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Development seed 15: a 3.3 s ar_track_alvar bundle jump 1.8 s in, while the boat
    # turns; only the dock's 8 cm tag (at 1.1-1.6 m, sigma 0.17 m) survives fg's gates,
    # and the simulated GNSS fix (1.5 m, wandering over 45 s) comes every second.
    return simulate_alvar(tmp_path_factory.mktemp("bundle_jump_15"), seed=15, duration_s=10.0)


def test_fg_declares_itself_lost_through_a_bundle_jump_and_stays_bounded(
        bundle_jump_run: Path) -> None:
    result = replay(ReplayConfig(bags=(bundle_jump_run / "run.bag",), estimators=("fg",),
                                 detections=DetectionSource.PRECOMPUTED, write_mcap=False,
                                 progress=False))
    run = result.runs[0]
    assert run.history is not None
    lost = sum(1 for report in run.history if report.lost)
    # Counting the 1.5 m GNSS fix as seen (the bug) never declares lost and the IMU runs
    # 2.07 m off in 5 s; counting the lone tag as seen, 1.52 m; fixed: 0.26 m, 5 frames
    # lost (their zero-speed prior bounds the IMU).
    assert lost >= 3
    assert run.metrics["ape_translation_m"]["max"] < 0.5
