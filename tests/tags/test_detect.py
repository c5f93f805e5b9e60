"""TagDetector on rendered fisheye frames (known truth) and on the real swatbotics photos."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from tags.camera import CameraModel
from tags.detect import DetectorConfig, RectifiedViews, TagDetector
from tags.errors import DetectionError
from tags.images import load_image_gray
from tags.layout import TagLayout, TagSpec
from tags.synthetic import SyntheticTag, render_tags, textured_background
from tags.types import CameraInfo
from tests.tags.conftest import PHOTOS, layout_of


def _side_px(corners: np.ndarray) -> float:
    return float(np.min(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)))


def test_every_rendered_tag_of_20_px_or_more_is_found_with_subpixel_corners(
        pool_camera: CameraModel, fisheye_scenes: list) -> None:
    detector = TagDetector(pool_camera, None, default_size_m=0.12)
    errors, expected, found = [], 0, 0
    for image, truth, _ in fisheye_scenes:
        detections = {d.tag_id: d for d in detector.detect_corners(image)}
        assert set(detections) <= set(truth)  # no false positives
        for tag_id, corners in truth.items():
            if _side_px(corners) < 20.0:
                continue
            expected += 1
            if tag_id in detections:
                found += 1
                errors.append(np.linalg.norm(detections[tag_id].corners_px - corners, axis=1))
    assert expected >= 15
    assert found / expected >= 0.98
    rmse = float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))
    # 0.09 px today; edge offsets carried to ideal pixels without the lens Jacobian give 0.20.
    assert rmse <= 0.15


def test_detected_corners_start_at_the_official_top_left(pool_camera: CameraModel) -> None:
    # A tag straight ahead, upright, rotated 30 deg in-plane: corner 0 must be the
    # projection of the tag frame's (-s/2, +s/2) corner, whatever OpenCV's convention.
    rng = np.random.default_rng(1)
    R = np.diag([1.0, -1.0, -1.0]) @ gtsam.Rot3.Rz(np.radians(30.0)).matrix()
    tag = SyntheticTag(5, 0.12, gtsam.Pose3(gtsam.Rot3(R), np.array([0.05, 0.02, 0.8])))
    image, truth = render_tags(pool_camera, [tag], textured_background(1280, 720, rng))
    (obs,) = TagDetector(pool_camera, layout_of([tag])).detect(image, stamp_ns=7)
    np.testing.assert_allclose(obs.corners_px, truth[5], atol=0.3)
    assert obs.stamp_ns == 7 and obs.size_m == 0.12
    t_true = np.array([0.05, 0.02, 0.8])
    assert np.linalg.norm(np.asarray(obs.best.T_cam_tag.translation()) - t_true) < 0.01
    assert np.allclose(obs.best.T_cam_tag.rotation().matrix(), R, atol=0.05)


def test_observations_carry_both_ippe_solutions_sorted_by_error(
        pool_camera: CameraModel, fisheye_scenes: list) -> None:
    image, _, tags = fisheye_scenes[0]
    observations = TagDetector(pool_camera, layout_of(tags)).detect(image, 0)
    assert observations
    for obs in observations:
        assert len(obs.solutions) == 2
        assert obs.solutions[0].reprojection_rms_px <= obs.solutions[1].reprojection_rms_px
        assert obs.hamming <= 2 and obs.decision_margin > 20.0


def test_tags_missing_from_the_layout_are_counted_and_skipped(
        pool_camera: CameraModel, fisheye_scenes: list) -> None:
    image, _, tags = fisheye_scenes[1]
    keep = tags[: len(tags) // 2]
    detector = TagDetector(pool_camera, layout_of(keep))
    observations = detector.detect(image, 0)
    assert {o.tag_id for o in observations} <= {t.tag_id for t in keep}
    assert detector.stats["unknown_id"] >= 1


def test_roi_tracking_finds_what_the_full_frame_finds_and_searches_less(
        pool_camera: CameraModel, fisheye_scenes: list) -> None:
    image, _, tags = fisheye_scenes[2]
    layout = layout_of(tags)
    full = {o.tag_id for o in TagDetector(pool_camera, layout).detect(image, 0)}
    tracker = TagDetector(pool_camera, layout, DetectorConfig(full_frame_every_n=3))
    identity = gtsam.Pose3()  # the scene's map frame is the camera frame
    for frame in range(3):
        found = {o.tag_id for o in tracker.detect(image, frame, identity)}
        assert found == full
    assert tracker.stats["full_frame_passes"] == 1
    # Frames 1 and 2 re-measure the tracked tags without any quad search.
    assert tracker.stats["tracked"] == 2 * len(full)
    assert tracker.stats["roi_passes"] == 0


def _wall_tag(off_axis_deg: float, range_m: float) -> SyntheticTag:
    # A tag on a slip wall: its normal points across the optical axis, not at the camera.
    a = np.radians(off_axis_deg)
    z = np.array([-1.0, 0.0, 0.0])
    x = np.cross([0.0, -1.0, 0.0], z)
    R = np.column_stack([x, np.cross(z, x), z])
    centre = range_m * np.array([np.sin(a), 0.0, np.cos(a)])
    return SyntheticTag(3, 0.12, gtsam.Pose3(gtsam.Rot3(R), centre))


def test_a_near_off_axis_wall_tag_is_found_through_a_rectified_view(
        pool_camera: CameraModel) -> None:
    rng = np.random.default_rng(0)
    tag = _wall_tag(65.0, 0.4)
    image, truth = render_tags(pool_camera, [tag], textured_background(1280, 720, rng),
                               noise_std=2.0, rng=rng)
    layout = layout_of([tag])
    raw_only = TagDetector(pool_camera, layout,
                           DetectorConfig(rectified_views=RectifiedViews.NONE))
    assert raw_only.detect(image, 0) == []  # the bent tag defeats the raw detector
    tracker = TagDetector(pool_camera, layout, DetectorConfig(full_frame_every_n=100))
    tracker.detect(np.zeros_like(image), 0)  # the periodic full pass, on an empty frame
    (obs,) = tracker.detect(image, 1, gtsam.Pose3())
    assert tracker.stats["rectified_passes"] >= 1
    np.testing.assert_allclose(obs.corners_px, truth[3], atol=0.5)
    fixed = TagDetector(pool_camera, layout, DetectorConfig(rectified_views=RectifiedViews.FIXED))
    assert [o.tag_id for o in fixed.detect(image, 0)] == [3]


def test_an_undecodable_image_raises_a_detection_error_naming_the_file(tmp_path) -> None:
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(DetectionError, match=r"broken\.png"):
        load_image_gray(bad)
    with pytest.raises(DetectionError, match=r"missing\.png"):
        load_image_gray(tmp_path / "missing.png")


def test_a_frame_of_the_wrong_size_is_refused(pool_camera: CameraModel) -> None:
    with pytest.raises(DetectionError, match="1280"):
        TagDetector(pool_camera).detect(np.zeros((100, 100), np.uint8), 0)


def test_a_layout_of_another_family_is_refused(pool_camera: CameraModel) -> None:
    layout = TagLayout("tag25h9", {0: TagSpec(0, 0.1, gtsam.Pose3())})
    with pytest.raises(DetectionError, match="family"):
        TagDetector(pool_camera, layout)


def _photo_labels() -> dict[str, set[int]]:
    lines = (PHOTOS / "groundtruth.txt").read_text().splitlines()
    return {line.split()[0]: {int(v) for v in line.split()[1:]} for line in lines if line.strip()}


@pytest.mark.skipif(not PHOTOS.is_dir(), reason="../shared/realdata not present")
def test_real_photos_give_the_hand_labelled_id_sets_on_at_least_68_of_72() -> None:
    K = np.array([[765.0, 0.0, 393.72], [0.0, 764.18, 304.66], [0.0, 0.0, 1.0]])
    camera = CameraModel(CameraInfo(816, 612, K, np.zeros(5), "plumb_bob"))
    detector = TagDetector(camera, None, default_size_m=0.1)
    labels = _photo_labels()
    exact = 0
    false_ids = 0
    for name, wanted in labels.items():
        got = {d.tag_id for d in detector.detect_corners(load_image_gray(PHOTOS / name))}
        exact += got == wanted
        false_ids += len(got - wanted)
    assert len(labels) == 72
    assert exact >= 68
    assert false_ids == 0


def _frontal_tags_on_a_pinhole() -> tuple[CameraModel, np.ndarray, dict]:
    """Six large (~75 px), slightly tilted tags in front of a distortion-free camera."""
    K = np.array([[700.0, 0.0, 639.5], [0.0, 700.0, 359.5], [0.0, 0.0, 1.0]])
    camera = CameraModel(CameraInfo(1280, 720, K, np.zeros(5), "plumb_bob"))
    tags = []
    for k, (x, y) in enumerate([(-0.5, -0.2), (0.0, -0.2), (0.5, -0.2),
                                (-0.5, 0.25), (0.0, 0.25), (0.5, 0.25)]):
        R = gtsam.Rot3.RzRyRx(np.pi + 0.05 * k, 0.1 * (k % 3) - 0.1, 0.2 - 0.05 * k)
        tags.append(SyntheticTag(k, 0.2, gtsam.Pose3(R, np.array([x, y, 1.8]))))
    rng = np.random.default_rng(5)
    image, truth = render_tags(camera, tags, textured_background(1280, 720, rng),
                               noise_std=1.0, rng=rng, blur_sigma_px=0.5)
    return camera, image, truth


def test_corners_from_the_decimated_pass_land_in_full_resolution_pixels() -> None:
    # Only the large window (searched at half resolution), no edge refinement: OpenCV's
    # corners are noisy there, but a wrong scale-back (2 x without the half-pixel shift
    # of the pixel centres) biases every corner by -0.5 px in x and y.
    camera, image, truth = _frontal_tags_on_a_pinhole()
    config = DetectorConfig(threshold_windows_px=(23,), edge_refinement=False)
    found = {d.tag_id: d for d in TagDetector(camera, None, config).detect_corners(image)}
    assert set(found) == set(truth)
    bias = np.mean([found[i].corners_px - truth[i] for i in truth], axis=(0, 1))
    assert np.all(np.abs(bias) < 0.25), bias  # 0.09 px today
    # Refined on the full image, the same quads give sub-pixel corners.
    refined = TagDetector(camera, None, DetectorConfig(threshold_windows_px=(23,)))
    errors = np.concatenate([np.linalg.norm(d.corners_px - truth[d.tag_id], axis=1)
                             for d in refined.detect_corners(image)])
    assert errors.size == 24 and float(np.sqrt(np.mean(errors**2))) <= 0.2  # 0.15 today
