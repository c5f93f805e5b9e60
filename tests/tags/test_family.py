"""The official tag bitmaps and the one place OpenCV corners become official corners."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tags.errors import DetectionError
from tags.family import (
    aruco_dictionary,
    from_official_corners,
    official_tag_bits,
    official_tag_image,
    opencv_quarter_turns,
    to_official_corners,
)

# Tag 0 of tag36h11 inside the black border (1 = white), pinned as a regression value; the
# AprilTag 3 test below is the independent check that such grids are the official images.
TAG0_DATA = np.array([
    [1, 1, 0, 1, 0, 1],
    [0, 1, 1, 1, 0, 1],
    [0, 1, 1, 0, 0, 0],
    [1, 0, 1, 0, 0, 0],
    [0, 1, 0, 1, 1, 0],
    [0, 0, 0, 1, 0, 0],
], dtype=bool)


def _upscale(image: np.ndarray, px_per_cell: int, margin_px: int) -> np.ndarray:
    big = cv2.resize(image, None, fx=px_per_cell, fy=px_per_cell,
                     interpolation=cv2.INTER_NEAREST)
    return np.pad(big, margin_px, constant_values=255)


def test_official_image_is_quiet_zone_border_and_table_bits() -> None:
    for tag_id in (0, 1, 7, 300, 586):
        image = official_tag_image(tag_id)
        bits = official_tag_bits(tag_id)
        assert image.shape == (10, 10) and image.dtype == np.uint8
        assert np.all(image[0, :] == 255) and np.all(image[:, -1] == 255)
        assert not bits[0, :].any() and not bits[-1, :].any()
        assert not bits[:, 0].any() and not bits[:, -1].any()
        np.testing.assert_array_equal(image[1:-1, 1:-1] == 255, bits)
    np.testing.assert_array_equal(official_tag_bits(0)[1:-1, 1:-1], TAG0_DATA)


def test_quiet_zone_width_is_configurable() -> None:
    assert official_tag_image(3, quiet_zone_cells=0).shape == (8, 8)
    assert official_tag_image(3, quiet_zone_cells=2).shape == (12, 12)


def test_unknown_ids_and_families_raise_detection_errors() -> None:
    with pytest.raises(DetectionError):
        official_tag_bits(587)
    with pytest.raises(DetectionError):
        official_tag_bits(0, "tag99h1")
    with pytest.raises(DetectionError):
        aruco_dictionary("not_a_family")


def test_opencv_36h11_is_the_official_pattern_turned_half_round() -> None:
    assert opencv_quarter_turns("tag36h11") == 2
    assert opencv_quarter_turns("DICT_5X5_1000") == 0


def test_apriltag3_decodes_the_official_image_with_official_corners() -> None:
    apriltags = pytest.importorskip("pupil_apriltags")
    detector = apriltags.Detector(families="tag36h11")
    for tag_id in (0, 5, 42, 586):
        image = _upscale(official_tag_image(tag_id), 40, 50)
        (found,) = detector.detect(image)
        assert found.tag_id == tag_id
        # AprilTag 3 lists BL, BR, TR, TL; the black square spans 90..410 px.
        tl = found.corners[3]
        assert np.allclose(tl, [90.0, 90.0], atol=1.0)


def test_opencv_corners_after_normalisation_follow_official_tl_tr_br_bl() -> None:
    dictionary = aruco_dictionary("tag36h11")
    detector = cv2.aruco.ArucoDetector(dictionary)
    params = detector.getDetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector.setDetectorParameters(params)
    # Black square corners of a 10-cell image at 20 px per cell: cells 1..9.
    px_per_cell = 20
    square = np.array([[1, 1], [9, 1], [9, 9], [1, 9]], float) * px_per_cell - 0.5
    target = np.array([[180.0, 120.0], [420.0, 160.0], [400.0, 430.0], [150.0, 380.0]])
    H = cv2.getPerspectiveTransform(square.astype(np.float32), target.astype(np.float32))
    for tag_id in (0, 17, 200):
        tag = cv2.resize(official_tag_image(tag_id), None, fx=px_per_cell, fy=px_per_cell,
                         interpolation=cv2.INTER_NEAREST)
        image = cv2.warpPerspective(tag, H, (600, 600), flags=cv2.INTER_LINEAR,
                                    borderValue=255)
        corners, ids, _ = detector.detectMarkers(image)
        assert ids is not None and np.asarray(ids).ravel().tolist() == [tag_id]
        official = to_official_corners(corners[0].reshape(4, 2))
        np.testing.assert_allclose(official, target, atol=0.5)
        np.testing.assert_allclose(from_official_corners(official), corners[0].reshape(4, 2))
