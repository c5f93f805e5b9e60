"""Batch quad decoding agrees with the one-quad decoder; closed-form homographies with OpenCV."""

from __future__ import annotations

import cv2
import numpy as np

from tags.camera import CameraModel
from tags.decode import _median_rows, _square_to_quads, decode_quad, decode_quads
from tags.family import aruco_dictionary
from tags.types import Image


def _candidate_quads(image: Image) -> np.ndarray:
    """OpenCV's accepted and rejected quads on an image, both windings."""
    params = cv2.aruco.DetectorParameters()
    params.adaptiveThreshWinSizeMin = params.adaptiveThreshWinSizeMax = 7
    params.minMarkerPerimeterRate = 0.01
    corners, _, rejected = cv2.aruco.ArucoDetector(
        aruco_dictionary("tag36h11"), params).detectMarkers(image)
    quads = np.array([np.asarray(q, dtype=float).reshape(4, 2)
                      for q in list(corners) + list(rejected)])
    return np.concatenate([quads, quads[:, ::-1]])


def test_batch_decode_gives_what_one_quad_decode_gives_on_detector_quads(
        pool_camera: CameraModel, fisheye_scenes: list) -> None:
    decoded = failed = 0
    for image, truth, _ in fisheye_scenes:
        quads = _candidate_quads(image)
        batch = decode_quads(image, quads, "tag36h11", 2)
        assert len(batch) == len(quads)
        for quad, got in zip(quads, batch):
            want = decode_quad(image, quad, "tag36h11", 2)
            assert (got is None) == (want is None)
            if want is None:
                failed += 1
                continue
            decoded += 1
            assert got is not None and got.tag_id == want.tag_id in truth
            assert got.hamming == want.hamming
            assert np.allclose(got.corners_px, want.corners_px)
            assert abs(got.decision_margin - want.decision_margin) < 1e-6
    # Both outcomes are exercised: the tags (either winding) and the non-tag quads.
    assert decoded >= 20 and failed >= 5


def test_square_to_quad_homographies_match_opencv() -> None:
    rng = np.random.default_rng(2)
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    quads = 100.0 + square[None] * rng.uniform(10, 80, (40, 1, 1)) + rng.normal(0, 6, (40, 4, 2))
    H = _square_to_quads(quads, 8.0)
    for quad, h in zip(quads, H):
        ref = cv2.getPerspectiveTransform((8.0 * square).astype(np.float32),
                                          quad.astype(np.float32))
        assert np.allclose(h / h[2, 2], ref / ref[2, 2], rtol=1e-4, atol=1e-4)


def test_row_medians_are_numpys_medians_for_odd_and_even_rows() -> None:
    rng = np.random.default_rng(3)
    for width in (5, 7, 28, 36):  # the cell rings' sizes are even; odd for completeness
        values = rng.uniform(0.0, 255.0, (40, width))
        values[:, ::3] = np.round(values[:, ::3])  # ties, as grey levels have
        assert np.array_equal(_median_rows(values), np.median(values, axis=1))
