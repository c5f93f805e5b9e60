"""berth against AprilTag 3 on the real swatbotics mapping photos (the development set).

The hallway photos are held out: they are only run by `tools/bench/photos.py`.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from tags.camera import CameraModel
from tags.detect import DetectorConfig, TagDetector
from tags.images import load_image_gray
from tags.layout import TagLayout, TagSpec
from tags.synthetic import SyntheticTag, render_tags, textured_background
from tests.tags.conftest import PHOTOS
from tools.bench.photos import _camera, compare_photo

# The photos with the most tags (4 to 6 each), and both kinds of hard case.
BUSY = ["IMG_1410.JPG", "IMG_1414.JPG", "IMG_1419.JPG", "IMG_1423.JPG", "IMG_1451.JPG",
        "IMG_1452.JPG", "IMG_1455.JPG", "IMG_1457.JPG"]
# AprilTag 3 decodes tag 1 here; OpenCV reads its quad as another id and berth's re-read
# rejects it (known miss, reported by the bench).
KNOWN_MISSES = {"IMG_1450.JPG": [1]}


def test_without_a_world_every_copy_of_an_id_is_reported(pool_camera: CameraModel) -> None:
    R = np.diag([1.0, -1.0, -1.0])  # facing the camera
    copies = [SyntheticTag(7, 0.12, gtsam.Pose3(gtsam.Rot3(R), np.array([x, 0.0, 1.0])))
              for x in (-0.3, 0.0, 0.3)]
    rng = np.random.default_rng(4)
    image, _ = render_tags(pool_camera, copies, textured_background(1280, 720, rng),
                           noise_std=2.0, rng=rng)
    no_world = TagDetector(pool_camera, None, default_size_m=0.12).detect(image, 0)
    assert [o.tag_id for o in no_world] == [7, 7, 7]
    xs = [float(o.corners_px[:, 0].mean()) for o in no_world]
    assert xs == sorted(xs) and min(np.diff(xs)) > 100.0  # three places, left to right
    layout = TagLayout("tag36h11", {7: TagSpec(7, 0.12, copies[1].T_cam_tag)})
    assert [o.tag_id for o in TagDetector(pool_camera, layout).detect(image, 0)] == [7]


def _apriltag3() -> object:
    apriltags = pytest.importorskip("pupil_apriltags")
    return apriltags.Detector(families="tag36h11", nthreads=1, quad_decimate=1.0)


def _compare(names: list[str]) -> dict[str, dict]:
    import cv2

    from tags.family import aruco_dictionary

    apriltag3 = _apriltag3()
    opencv = cv2.aruco.ArucoDetector(aruco_dictionary("tag36h11"))
    berth = TagDetector(_camera(816, 612), None, DetectorConfig(image_gamma=1.0),
                        default_size_m=0.1)
    try:
        return {n: compare_photo(load_image_gray(PHOTOS / n), berth, apriltag3, opencv)
                for n in names}
    finally:
        apriltag3.tag_detector_ptr = None  # type: ignore[attr-defined]  # see the bench


@pytest.mark.skipif(not PHOTOS.is_dir(), reason="needs ../shared/realdata")
def test_berth_finds_every_tag_apriltag3_finds_with_corners_close_to_apriltag3s() -> None:
    results = _compare(BUSY)
    assert sum(r["apriltag3"] for r in results.values()) >= 30
    for name, r in results.items():
        assert r["berth_missing_apriltag3"] == [], name
    distances = np.concatenate([r["corner_max_px"] for r in results.values()])
    # Same pixel convention and corner order: the corners agree, tag by tag (a 0.5 px
    # convention slip or a corner-order slip puts the median far above 0.2 px). Not yet
    # every tag is within 0.3 px (the goal): 88% are on these photos.
    assert np.median(distances) < 0.2
    assert np.mean(distances <= 0.3) >= 0.85


@pytest.mark.slow
@pytest.mark.skipif(not PHOTOS.is_dir(), reason="needs ../shared/realdata")
def test_on_every_development_photo_berth_finds_what_apriltag3_finds() -> None:
    names = sorted(p.name for p in PHOTOS.glob("IMG_*.JPG"))
    results = _compare(names)
    missing = {n: r["berth_missing_apriltag3"] for n, r in results.items()
               if r["berth_missing_apriltag3"]}
    assert missing == KNOWN_MISSES
