"""Checkerboard calibration: the real reference set, rendered fisheye boards, fragile views."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from tags.calibrate import (
    CalibrationModel,
    Checkerboard,
    calibrate_camera,
    calibrate_from_corners,
    coverage_image,
)
from tags.camera import CameraModel
from tags.errors import CalibrationError
from tags.images import load_image_gray
from tags.synthetic import random_board_pose, render_checkerboard, textured_background
from tests.tags.conftest import PHOTOS

CALIBRATION = PHOTOS / "calibration"
AUTHOR_FX_FY_CX_CY = np.array([765.00, 764.18, 393.72, 304.66])


def _board_pose(rng: np.random.Generator, board: Checkerboard, max_off_axis_deg: float,
                range_m: tuple[float, float]) -> gtsam.Pose3:
    return random_board_pose(rng, board.cols, board.rows, board.square_m, max_off_axis_deg,
                             range_m)


@pytest.mark.skipif(not CALIBRATION.is_dir(), reason="../shared/realdata not present")
def test_the_real_checkerboard_set_recovers_the_authors_intrinsics_within_one_percent(
        tmp_path) -> None:
    views = [(p.name, load_image_gray(p)) for p in sorted(CALIBRATION.glob("IMG_*.JPG"))]
    result = calibrate_camera(views, Checkerboard(7, 5, 0.03), CalibrationModel.PINHOLE)
    K = result.camera_info.K
    ours = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    assert np.all(np.abs(ours - AUTHOR_FX_FY_CX_CY) / AUTHOR_FX_FY_CX_CY < 0.01)
    assert result.rms_px < 0.5
    assert len(result.per_image_rms_px) + len(result.dropped) == 17
    coverage = coverage_image(result)
    assert coverage.shape == (612, 816, 3) and (coverage < 255).any()
    # k1, k2 only by default, so the result converts to gtsam's Cal3DS2.
    CameraModel(result.camera_info).to_gtsam()


@pytest.mark.slow
def test_rendered_fisheye_checkerboards_recover_the_simulated_lens(pool_camera) -> None:
    camera = pool_camera.scaled(960, 540)
    board = Checkerboard(9, 6, 0.05)
    rng = np.random.default_rng(0)
    views = []
    for index in range(10):
        T = _board_pose(rng, board, 55.0, (0.45, 0.8))
        image, _ = render_checkerboard(camera, T, board.cols, board.rows, board.square_m,
                                       textured_background(960, 540, rng, 160.0),
                                       supersample=2, noise_std=1.5, rng=rng)
        views.append((f"view{index}", image))
    result = calibrate_camera(views, board, CalibrationModel.FISHEYE)
    K, D = result.camera_info.K, result.camera_info.D
    assert np.allclose(np.diag(K)[:2], np.diag(camera.K)[:2], rtol=0.005)
    assert np.allclose(K[:2, 2], camera.K[:2, 2], atol=1.5)
    assert result.rms_px < 0.3
    # The lens itself: compare where it images rays across the field, not raw k's.
    rays = np.array([[np.sin(a), 0.0, np.cos(a)] for a in np.radians([10, 30, 50, 70])])
    fitted = CameraModel(result.camera_info)
    assert np.abs(fitted.project(rays) - camera.project(rays)).max() < 2.0
    assert D.shape == (4,)


def _projected_views(camera: CameraModel, board: Checkerboard, count: int, seed: int
                     ) -> dict[str, np.ndarray]:
    import cv2

    rng = np.random.default_rng(seed)
    views = {}
    obj = board.object_points()
    for index in range(count):
        T = _board_pose(rng, board, 50.0, (0.5, 0.9))
        R = T.rotation().matrix()
        rvec, _ = cv2.Rodrigues(R)
        px, _ = cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3), rvec,
                                          np.asarray(T.translation()), camera.K, camera.D)
        views[f"view{index}"] = px.reshape(-1, 2) + rng.normal(0, 0.1, (len(obj), 2))
    return views


def test_fisheye_calibration_drops_a_view_that_breaks_it_instead_of_crashing(
        pool_camera) -> None:
    board = Checkerboard(9, 6, 0.05)
    views = _projected_views(pool_camera, board, 8, seed=3)
    # A view whose corners are all one point: OpenCV's fisheye solver cannot use it.
    views["degenerate"] = np.tile(views["view0"][:1], (board.cols * board.rows, 1))
    result = calibrate_from_corners(views, pool_camera.size, board, CalibrationModel.FISHEYE)
    assert "degenerate" in result.dropped
    assert "degenerate" not in result.per_image_rms_px
    assert np.allclose(result.camera_info.K[0, 0], pool_camera.K[0, 0], rtol=0.01)


def test_too_few_usable_views_raise_a_calibration_error(pool_camera) -> None:
    board = Checkerboard(9, 6, 0.05)
    views = _projected_views(pool_camera, board, 2, seed=4)
    with pytest.raises(CalibrationError, match="usable views"):
        calibrate_from_corners(views, pool_camera.size, board, CalibrationModel.FISHEYE)


def test_a_board_without_inner_corners_is_refused() -> None:
    with pytest.raises(CalibrationError):
        Checkerboard(1, 5, 0.03)
