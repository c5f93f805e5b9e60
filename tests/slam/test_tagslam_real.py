"""Real data: tagslam_test (apriltag_msgs corners, Kalibr radtan with k3, no IMU).

The non-fixed tags are surveyed first (anchored by the one fixed tag), then the
camera-only estimator runs on the surveyed layout; both are compared with TagSLAM's
reference trajectory, without any alignment.
"""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
import pytest

from slam import EstimatorConfig, Mode, make_estimator
from slam.mapping import MappingConfig, survey_tags
from tags.rig import ImuNoise, RigConfig

DATA = Path(__file__).resolve().parents[3] / "shared" / "realdata" / "tagslam_test"

pytestmark = pytest.mark.skipif(not (DATA / "test_16").exists(), reason="no tagslam_test data")


def _errors_vs_reference(trajectory, reference) -> np.ndarray:
    ref = {int(s): reference.pose(i) for i, s in enumerate(reference.stamps_ns)}
    return np.array([np.linalg.norm(trajectory.pose(i).translation()
                                    - ref[int(s)].translation())
                     for i, s in enumerate(trajectory.stamps_ns) if int(s) in ref])


@pytest.mark.parametrize("example", ["test_16", pytest.param("test_17", marks=pytest.mark.slow)])
def test_camera_only_estimate_agrees_with_tagslam_within_a_centimetre(example: str) -> None:
    from tools.bench.tagslam_data import load_recording

    recording = load_recording(DATA / example)
    survey = survey_tags(recording.frames, recording.layout, recording.camera,
                         MappingConfig(max_frames=None))
    assert len(survey.surveyed_ids) >= 2
    assert survey.rms_px < 0.5
    rig = RigConfig(recording.T_rig_cam, gtsam.Pose3(), ImuNoise())
    for mode in (Mode.ONLINE, Mode.SMOOTHER):
        config = EstimatorConfig(layout=survey.layout, camera=recording.camera, rig=rig,
                                 use_imu=False, water_prior=False, mode=mode)
        estimator = make_estimator("fg", config)
        for stamp_ns, observations in recording.frames:
            estimator.add_tags(stamp_ns, observations)
        errors = _errors_vs_reference(estimator.finish(), recording.reference)
        assert len(errors) > 0.95 * len(recording.frames)
        assert np.sqrt(np.mean(errors**2)) < 0.01, mode
        assert errors.max() < 0.03, mode
