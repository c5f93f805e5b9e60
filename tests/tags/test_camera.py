"""Camera models agree with OpenCV and gtsam, and the fisheye inverse reaches the lens edge."""

from __future__ import annotations

from pathlib import Path

import cv2
import gtsam
import numpy as np
import pytest

from tags.camera import CameraModel, kannala_brandt_distort, kannala_brandt_undistort
from tags.camera_yaml import load_camera_info
from tags.errors import CameraModelError
from tags.types import CameraInfo

POOL = Path(__file__).resolve().parents[2] / "datasets" / "pool"
K_PINHOLE = np.array([[765.0, 0.0, 393.7], [0.0, 764.2, 304.7], [0.0, 0.0, 1.0]])


def _pool_camera() -> CameraModel:
    return CameraModel(load_camera_info(POOL / "camera.yaml"))


def _pinhole(D: list[float], model: str = "plumb_bob") -> CameraModel:
    return CameraModel(CameraInfo(816, 612, K_PINHOLE, np.array(D), model))


def _points_in_front(count: int, half_angle_rad: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    theta = rng.uniform(0.0, half_angle_rad, count)
    phi = rng.uniform(-np.pi, np.pi, count)
    rays = np.column_stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                            np.cos(theta)])
    return rays * rng.uniform(0.3, 20.0, (count, 1))


def test_fisheye_projection_matches_cv2_fisheye() -> None:
    camera = _pool_camera()
    pts = _points_in_front(500, np.radians(85.0))
    expected, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                            camera.K, camera.D)
    np.testing.assert_allclose(camera.project(pts), expected.reshape(-1, 2), atol=1e-9)


def test_fisheye_unproject_inverts_projection_beyond_ninety_degrees() -> None:
    camera = _pool_camera()
    pts = _points_in_front(2000, np.radians(100.0), seed=1)
    pixels = camera.project(pts)
    rays = camera.unproject(pixels)
    unit = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    np.testing.assert_allclose(rays, unit, atol=1e-10)
    assert np.degrees(np.arccos(unit[:, 2])).max() > 95.0


def test_pool_fisheye_image_corners_are_about_ninety_degrees_off_axis() -> None:
    camera = _pool_camera()
    w, h = camera.size
    corners = np.array([[0.0, 0.0], [w - 1, 0.0], [w - 1, h - 1], [0.0, h - 1]])
    rays = camera.unproject(corners)
    angles_deg = np.degrees(np.arccos(rays[:, 2]))
    assert np.all(np.isfinite(rays))
    assert np.all(angles_deg > 88.0) and np.all(angles_deg < 95.0)
    np.testing.assert_allclose(camera.project(rays), corners, atol=1e-8)
    edge = camera.unproject(np.array([[0.0, (h - 1) / 2]]))
    assert abs(np.degrees(np.arccos(edge[0, 2])) - 80.0) < 1.5  # 160 deg HFOV


def test_kannala_brandt_inverse_is_exact_on_a_dense_grid() -> None:
    k = np.array([0.02, -0.01, 0.003, -0.0005])
    theta = np.linspace(0.0, 1.8, 10001)
    recovered = kannala_brandt_undistort(kannala_brandt_distort(theta, k), k)
    np.testing.assert_allclose(recovered, theta, atol=1e-12)


def test_fisheye_undistort_points_match_cv2_in_the_central_field() -> None:
    camera = _pool_camera()
    pixels = camera.project(_points_in_front(300, np.radians(60.0), seed=2))
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    expected = cv2.fisheye.undistortPoints(pixels.reshape(-1, 1, 2), camera.K, camera.D,
                                           criteria=criteria).reshape(-1, 2)
    np.testing.assert_allclose(camera.undistort_points(pixels), expected, atol=1e-7)


@pytest.mark.parametrize(("D", "model"), [
    ([-0.25, 0.12, 0.001, -0.002, 0.05], "plumb_bob"),
    ([0.3, -0.1, 0.001, 0.002, 0.01, 0.6, -0.05, 0.02], "rational_polynomial"),
])
def test_pinhole_unproject_inverts_projection(D: list[float], model: str) -> None:
    camera = _pinhole(D, model)
    pts = _points_in_front(400, np.radians(25.0), seed=3)
    expected, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                    camera.K, camera.D)
    pixels = camera.project(pts)
    np.testing.assert_allclose(pixels, expected.reshape(-1, 2), atol=1e-9)
    unit = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    np.testing.assert_allclose(camera.unproject(pixels), unit, atol=1e-8)


def test_gtsam_fisheye_calibration_projects_like_cv2() -> None:
    camera = _pool_camera()
    cal = camera.to_gtsam()
    assert isinstance(cal, gtsam.Cal3Fisheye)
    pts = _points_in_front(200, np.radians(80.0), seed=4)
    ours = camera.project(pts)
    theirs = np.array([cal.uncalibrate(p[:2] / p[2]) for p in pts])
    assert np.abs(ours - theirs).max() < 1e-6


def test_gtsam_cal3ds2_projects_like_cv2_for_plumb_bob_without_k3() -> None:
    camera = _pinhole([-0.25, 0.12, 0.001, -0.002, 0.0])
    cal = camera.to_gtsam()
    assert isinstance(cal, gtsam.Cal3DS2)
    pts = _points_in_front(200, np.radians(25.0), seed=5)
    theirs = np.array([cal.uncalibrate(p[:2] / p[2]) for p in pts])
    assert np.abs(camera.project(pts) - theirs).max() < 1e-6


def test_gtsam_conversion_rejects_radial_terms_cal3ds2_lacks() -> None:
    with pytest.raises(CameraModelError, match="k3"):
        _pinhole([-0.25, 0.12, 0.0, 0.0, 0.05]).to_gtsam()


def test_pinhole_points_behind_the_camera_project_to_nan() -> None:
    camera = _pinhole([0.0] * 5)
    assert np.all(np.isnan(camera.project(np.array([[0.0, 0.0, -1.0]]))))


def test_undistort_corners_of_a_distortion_free_lens_is_identity() -> None:
    camera = _pinhole([0.0] * 5)
    corners = np.array([[100.0, 100.0], [200.0, 110.0], [210.0, 220.0], [90.0, 205.0]])
    np.testing.assert_allclose(camera.undistort_corners(corners), corners, atol=1e-9)


@pytest.mark.parametrize("camera", [
    _pool_camera(),
    CameraModel(CameraInfo(1280, 720, np.array([[400.0, 2.5, 640.0], [0.0, 395.0, 360.0],
                                                [0.0, 0.0, 1.0]]),
                           _pool_camera().D, "equidistant")),
    CameraModel(CameraInfo(1280, 720, np.array([[400.0, 0.0, 640.0], [0.0, 370.0, 360.0],
                                                [0.0, 0.0, 1.0]]),
                           _pool_camera().D, "equidistant")),
    _pinhole([-0.3, 0.12, 0.001, -0.002, 0.0]),
], ids=["pool-fisheye", "skewed-fisheye", "non-square-fisheye", "plumb-bob"])
def test_ideal_to_raw_jacobian_matches_central_differences(camera: CameraModel) -> None:
    # The edge refiner moves tangents and offsets between raw and ideal pixels with this
    # Jacobian; a wrong term bends every fitted edge.
    rng = np.random.default_rng(3)
    w, h = camera.size
    ideal = rng.uniform((-0.2 * w, -0.2 * h), (1.2 * w, 1.2 * h), (400, 2))
    raw, jac = camera.ideal_to_raw_jacobian(ideal)
    assert np.allclose(raw, camera.ideal_to_raw(ideal), atol=1e-9, equal_nan=True)
    step = 1e-3
    columns = [(camera.ideal_to_raw(ideal + d) - camera.ideal_to_raw(ideal - d)) / (2 * step)
               for d in (np.array([step, 0.0]), np.array([0.0, step]))]
    numeric = np.stack(columns, axis=-1)
    finite = np.all(np.isfinite(numeric), axis=(1, 2))
    assert finite.sum() > 300
    # Forward differences (pinholes) are good to ~1e-4; the fisheye is closed form.
    tolerance = 1e-6 if camera.fisheye else 2e-3
    assert np.abs(jac[finite] - numeric[finite]).max() < tolerance
    assert np.abs(jac[finite]).max() > 0.3  # not a trivially small map
