"""A real radtan k3 is honoured by the corner factors or refused, never silently dropped."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from slam.config import RobustKernel
from slam.errors import EstimatorError
from slam.factors import calibration_of, corner_camera, corner_noise, corner_projection_factor
from tags.camera import CameraModel
from tags.types import CameraInfo

X = gtsam.symbol_shorthand.X
L = gtsam.symbol_shorthand.L

# tagslam_test's Kalibr-style lens with a k3 small enough that the old converter dropped it.
SMALL_K3 = 5e-4


def _lens(k3: float) -> CameraModel:
    K = np.array([[1506.9, 0.0, 641.2], [0.0, 1506.3, 524.5], [0.0, 0.0, 1.0]])
    return CameraModel(CameraInfo(1280, 1024, K, np.array([-0.233, 0.218, 1e-4, -1e-4, k3]),
                                  "plumb_bob"))


def test_a_small_k3_is_refused_by_the_native_calibration_with_its_value() -> None:
    with pytest.raises(EstimatorError, match="k3"):
        calibration_of(_lens(SMALL_K3))


def test_corner_factors_honour_a_small_k3_at_the_image_edge() -> None:
    camera = _lens(SMALL_K3)
    lens = corner_camera(camera)
    # Near the image corner k3 r^6 f is ~0.01 px: far above 1e-6, so dropping k3 shows.
    points = np.array([[0.40, 0.32, 1.0], [-0.41, -0.33, 1.0], [0.05, -0.02, 1.0]])
    measured = lens.measurement_px(camera.project(points))
    noise = corner_noise(1.0, RobustKernel.NONE, 1.0)
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3())
    worst_px = 0.0
    for i, (pixel, point) in enumerate(zip(measured, points, strict=True)):
        values.insert(L(i), point)
        factor = corner_projection_factor(pixel, noise, X(0), L(i), lens.calibration)
        worst_px = max(worst_px, float(np.max(np.abs(factor.unwhitenedError(values)))))
    assert worst_px < 1e-6


def test_a_lens_without_k3_keeps_the_native_cal3ds2() -> None:
    lens = corner_camera(_lens(0.0))
    assert not lens.undistort and isinstance(lens.calibration, gtsam.Cal3DS2)
