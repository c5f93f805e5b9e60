"""Tag-map estimation: survey unknown tags from synthetic frames with two anchors."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from slam.errors import EstimatorError
from slam.mapping import MappingConfig, fit_pose_to_corners, survey_tags
from slam.synthetic import boat_pose_at, observe_frame
from tags.layout import TagLayout, TagSpec


def _frames(layout, camera, rig, seconds=40.0, hz=5.0):
    rng = np.random.default_rng(5)
    frames = []
    for i in range(int(seconds * hz)):
        t = i / hz
        frames.append((int(t * 1e9), observe_frame(int(t * 1e9), boat_pose_at(t), layout, camera,
                                                   rig, rng, 0.5)))
    return frames


def test_pose_fit_recovers_a_tag_pose_from_its_corners() -> None:
    T = gtsam.Pose3(gtsam.Rot3.Ypr(0.3, -0.2, 1.1), np.array([1.0, -2.0, 0.3]))
    corners = TagSpec(0, 0.15, T).corners_map()
    fitted = fit_pose_to_corners(corners, 0.15)
    assert fitted.equals(T, 1e-9)


def test_two_anchor_tags_survey_the_rest_within_a_centimetre(layout, camera, rig) -> None:
    frames = _frames(layout, camera, rig)
    anchors = TagLayout(layout.family, {i: layout.tags[i] for i in (1, 2)})
    result = survey_tags(frames, anchors, camera, MappingConfig(max_frames=200))
    assert len(result.surveyed_ids) >= 5
    errors = [np.linalg.norm(result.layout.tags[i].T_map_tag.translation()
                             - layout.tags[i].T_map_tag.translation())
              for i in result.surveyed_ids]
    assert max(errors) < 0.01, dict(zip(result.surveyed_ids, errors))
    for i in result.surveyed_ids:
        cov = result.layout.tags[i].covariance
        assert cov is not None and np.all(np.diag(cov) > 0) and np.all(np.diag(cov) < 1e-3)
    assert result.rms_px < 1.0


def test_survey_without_a_visible_anchor_is_an_error(layout, camera, rig) -> None:
    frames = _frames(layout, camera, rig, seconds=2.0)
    far = TagLayout(layout.family, {999: TagSpec(999, 0.1, gtsam.Pose3())})
    with pytest.raises(EstimatorError, match="anchor"):
        survey_tags(frames, far, camera)
