"""Real data: tagslam_test (apriltag_msgs corners, Kalibr radtan with k3, no IMU).

The non-fixed tags are surveyed first (anchored by the one fixed tag), then the
camera-only estimator runs on the surveyed layout; both are compared with TagSLAM's
reference trajectory, without any alignment.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from slam import Mode
from slam.mapping import MappingConfig, survey_tags

DATA = Path(__file__).resolve().parents[3] / "shared" / "realdata" / "tagslam_test"

pytestmark = pytest.mark.skipif(not (DATA / "test_16").exists(), reason="no tagslam_test data")


@pytest.mark.parametrize("example", ["test_16", pytest.param("test_17", marks=pytest.mark.slow)])
def test_camera_only_estimate_agrees_with_tagslam_within_a_centimetre(example: str) -> None:
    from tools.bench.tagslam_data import camera_only_fg, errors_vs_reference, load_recording

    recording = load_recording(DATA / example)
    survey = survey_tags(recording.frames, recording.layout, recording.camera,
                         MappingConfig(max_frames=None))
    assert len(survey.surveyed_ids) >= 2
    assert survey.rms_px < 0.5
    for mode in (Mode.ONLINE, Mode.SMOOTHER):
        estimator = camera_only_fg(recording, survey.layout, mode)
        errors = errors_vs_reference(estimator.finish(), recording.reference)
        assert len(errors) > 0.95 * len(recording.frames)
        assert np.sqrt(np.mean(errors**2)) < 0.01, mode
        assert errors.max() < 0.03, mode
