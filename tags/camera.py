"""Camera models: pinhole with radtan (plumb_bob, rational_polynomial) and fisheye
(equidistant / Kannala-Brandt) — project, unproject, undistort, rescale.

OpenCV does the lens math (`cv2.projectPoints`, `cv2.fisheye.*`); this module only picks
the right call for the model and keeps shapes and conventions straight: pixels are in the
OpenCV convention (centre of the top-left pixel at (0, 0)); points are in the camera
optical frame (z forward, x right, y down).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tags.errors import CameraModelError
from tags.types import CameraInfo, FloatArray

__all__ = ["CameraModel"]

_ZERO3 = np.zeros(3)


@dataclass(frozen=True)
class CameraModel:
    """A calibrated camera built from ROS camera_info terms."""

    info: CameraInfo

    def __post_init__(self) -> None:
        if self.info.distortion_model not in ("plumb_bob", "rational_polynomial", "equidistant"):
            raise CameraModelError(f"unknown distortion model {self.info.distortion_model!r}")

    @property
    def fisheye(self) -> bool:
        """True for the equidistant (Kannala-Brandt) model."""
        return self.info.distortion_model == "equidistant"

    @property
    def K(self) -> FloatArray:
        """3x3 intrinsic matrix, px."""
        return np.asarray(self.info.K, dtype=float)

    @property
    def D(self) -> FloatArray:
        """Distortion coefficients."""
        return np.asarray(self.info.D, dtype=float)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height), px."""
        return self.info.width, self.info.height

    def project(self, points_cam: FloatArray) -> FloatArray:
        """Project Nx3 points in the optical frame to Nx2 pixels (NaN behind the camera).

        Args:
            points_cam: points, m, optical frame.

        Returns:
            Pixels (OpenCV convention); rows with z <= 0 are NaN.
        """
        pts = np.asarray(points_cam, dtype=float).reshape(-1, 3)
        out = np.full((pts.shape[0], 2), np.nan)
        front = pts[:, 2] > 1e-9
        if not np.any(front):
            return out
        obj = pts[front].reshape(-1, 1, 3)
        if self.fisheye:
            img, _ = cv2.fisheye.projectPoints(obj, _ZERO3, _ZERO3, self.K, self.D)
        else:
            img, _ = cv2.projectPoints(obj, _ZERO3, _ZERO3, self.K, self.D)
        out[front] = img.reshape(-1, 2)
        return out

    def undistort_points(self, pixels: FloatArray) -> FloatArray:
        """Map Nx2 raw pixels to Nx2 normalized image coordinates (x/z, y/z).

        Valid for rays in front of the camera (angle from the axis < 90 deg).
        """
        px = np.asarray(pixels, dtype=float).reshape(-1, 1, 2)
        if px.shape[0] == 0:
            return np.zeros((0, 2))
        if self.fisheye:
            # Tight criteria: OpenCV's default 10 iterations leave ~0.1 px at the edge.
            criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
            und = cv2.fisheye.undistortPoints(px, self.K, self.D, criteria=criteria)
        else:
            criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
            und = cv2.undistortPoints(px, self.K, self.D, None, None, None, criteria)
        return np.asarray(und, dtype=float).reshape(-1, 2)

    def unproject(self, pixels: FloatArray) -> FloatArray:
        """Map Nx2 raw pixels to Nx3 unit rays in the optical frame."""
        xy = self.undistort_points(pixels)
        rays = np.column_stack([xy, np.ones(len(xy))])
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    def scaled(self, width: int, height: int) -> CameraModel:
        """Return the same lens at another resolution (intrinsics scaled, same FOV)."""
        sx, sy = width / self.info.width, height / self.info.height
        K = self.K.copy()
        K[0, :] *= sx
        K[1, :] *= sy
        # Keep the pixel-centre convention: (0, 0) is the centre of the top-left pixel.
        K[0, 2] = (self.K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * sy - 0.5
        info = CameraInfo(width, height, K, self.D.copy(), self.info.distortion_model,
                          self.info.frame_id)
        return CameraModel(info)
