"""ROI tracking in TagDetector: re-measured tracks, periodic verification, re-finding."""

from __future__ import annotations

import gtsam
import numpy as np

from tags.camera import CameraModel
from tags.detect import DetectorConfig, TagDetector
from tags.layout import TagLayout, TagSpec
from tags.synthetic import SyntheticTag, render_tags, textured_background
from tags.types import Image
from tests.tags.conftest import layout_of

FRAME_NS = 66_666_667  # 15 Hz


def _facing_tag(tag_id: int, x_m: float, z_m: float = 1.0) -> SyntheticTag:
    # Upright, facing the camera (tag z toward the viewer = camera -z).
    R = np.diag([1.0, -1.0, -1.0])
    return SyntheticTag(tag_id, 0.12, gtsam.Pose3(gtsam.Rot3(R), np.array([x_m, 0.0, z_m])))


def _render(camera: CameraModel, tags: list[SyntheticTag], seed: int) -> Image:
    rng = np.random.default_rng(seed)
    background = textured_background(1280, 720, np.random.default_rng(100))
    image, _ = render_tags(camera, tags, background, noise_std=2.0, rng=rng,
                           blur_sigma_px=0.5)
    return image


def test_tracked_frames_match_full_frame_corners_and_search_only_for_missing_tags(
        pool_camera: CameraModel, fisheye_scenes: list) -> None:
    image, truth, tags = fisheye_scenes[0]
    layout = layout_of(tags)
    full = {o.tag_id: o for o in TagDetector(pool_camera, layout).detect(image, 0)}
    tracker = TagDetector(pool_camera, layout, DetectorConfig(full_frame_every_n=100))
    for frame in range(4):
        tracked = {o.tag_id: o for o in tracker.detect(image, frame * FRAME_NS,
                                                       gtsam.Pose3())}
        assert set(tracked) == set(full)
        for tag_id, obs in tracked.items():
            error_px = np.linalg.norm(obs.corners_px - truth[tag_id], axis=1).max()
            assert error_px < np.linalg.norm(full[tag_id].corners_px - truth[tag_id],
                                             axis=1).max() + 0.1
    assert tracker.stats["full_frame_passes"] == 1
    assert tracker.stats["tracked"] == 3 * len(full)
    # Only the layout's tags the full frame did not find are searched, twice at most.
    assert tracker.stats["roi_passes"] <= 2 * (len(tags) - len(full))


def test_a_tag_the_prediction_misses_is_found_again_within_half_a_second(
        pool_camera: CameraModel) -> None:
    # The layout puts tag 4 40 cm left of where it is: its predicted search box is
    # empty, so only the periodic full-frame pass can find it.
    seen, missed = _facing_tag(3, -0.25), _facing_tag(4, 0.25)
    wrong = _facing_tag(4, -0.15)
    layout = TagLayout("tag36h11", {3: TagSpec(3, 0.12, seen.T_cam_tag),
                                    4: TagSpec(4, 0.12, wrong.T_cam_tag)})
    tracker = TagDetector(pool_camera, layout)
    only_seen = _render(pool_camera, [seen], 0)
    both = _render(pool_camera, [seen, missed], 1)
    tracker.detect(only_seen, 0, gtsam.Pose3())  # full pass: tag 4 is not there yet
    appeared_ns = FRAME_NS
    found_ns = None
    for frame in range(1, 30):
        ids = {o.tag_id for o in tracker.detect(both, frame * FRAME_NS, gtsam.Pose3())}
        assert 3 in ids
        if 4 in ids:
            found_ns = frame * FRAME_NS
            break
    assert found_ns is not None
    assert found_ns - appeared_ns <= 500_000_000
    assert tracker.stats["roi_passes"] >= 1  # the wrong box was searched first


def test_a_tracked_tag_replaced_by_another_is_dropped_at_its_next_verification(
        pool_camera: CameraModel) -> None:
    # Same place, another id: the edges still fit, only the bits tell them apart.
    first, other = _facing_tag(5, 0.0), _facing_tag(9, 0.0)
    layout = TagLayout("tag36h11", {5: TagSpec(5, 0.12, first.T_cam_tag)})
    config = DetectorConfig(full_frame_every_n=100, verify_every_n=3)
    tracker = TagDetector(pool_camera, layout, config)
    assert [o.tag_id for o in tracker.detect(_render(pool_camera, [first], 0), 0,
                                             gtsam.Pose3())] == [5]
    swapped = _render(pool_camera, [other], 1)
    reported = [[o.tag_id for o in tracker.detect(swapped, f * FRAME_NS, gtsam.Pose3())]
                for f in range(1, 6)]
    # Frames 1 and 2 carry the track unverified; frame 3 re-reads the bits and drops it.
    assert reported[:2] == [[5], [5]]
    assert reported[2:] == [[], [], []]
    assert tracker.stats["track_lost_verify"] == 1


def test_a_full_pass_re_measures_tracked_tags_and_accepts_only_the_others(
        pool_camera: CameraModel, fisheye_scenes: list) -> None:
    # The periodic full pass is for tags the prediction misses: the tracked ones are
    # re-measured as on any frame (no refine-and-decode from scratch, the cost of a full
    # pass), and a tag the tracks do not hold is still accepted from it.
    image, truth, tags = fisheye_scenes[0]
    layout = layout_of(tags)
    tracker = TagDetector(pool_camera, layout, DetectorConfig(full_frame_every_n=2))
    first = {o.tag_id for o in tracker.detect(image, 0, gtsam.Pose3())}
    dropped = min(first)
    del tracker._tracks[dropped]  # as if its track had been lost
    tracker.detect(image, FRAME_NS, gtsam.Pose3())  # tracked frame: searches for it
    del tracker._tracks[dropped]
    frame = {o.tag_id: o for o in tracker.detect(image, 2 * FRAME_NS, gtsam.Pose3())}
    assert tracker.stats["full_frame_passes"] == 2
    assert set(frame) == first
    # Frame 1 tracked all but one, the full pass at frame 2 again all but the dropped one.
    assert tracker.stats["tracked"] == 2 * (len(first) - 1)
    for tag_id, obs in frame.items():
        assert np.linalg.norm(obs.corners_px - truth[tag_id], axis=1).max() < 0.5
