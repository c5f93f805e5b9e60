"""Camera models: pinhole with radtan (plumb_bob, rational_polynomial) and fisheye
(equidistant / Kannala-Brandt) — project, unproject, undistort, rescale, gtsam calibration.

Pinhole lenses use OpenCV's lens math (`cv2.projectPoints`, `cv2.undistortPoints`). The
fisheye model is written out here in numpy, vectorised, because OpenCV's
`cv2.fisheye.undistortPoints` returns x/z, which breaks down at and beyond 90 degrees off
axis, and the 160-degree lens has its image corners there; the forward model agrees with
`cv2.fisheye.projectPoints` to float precision where both are defined (z > 0).

Pixels are in the OpenCV convention (centre of the top-left pixel at (0, 0)); points are
in the camera optical frame (z forward, x right, y down).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import gtsam
import numpy as np

from tags.errors import CameraModelError
from tags.types import CameraInfo, FloatArray

__all__ = ["CameraModel", "kannala_brandt_distort", "kannala_brandt_max_angle",
           "kannala_brandt_undistort", "plane_homography"]

_ZERO3 = np.zeros(3)
_MODELS = ("plumb_bob", "rational_polynomial", "equidistant")
# Newton on the Kannala-Brandt polynomial converges quadratically from theta = theta_d for
# realistic lenses; 12 steps reach 1e-15 rad even at the lens edge.
_NEWTON_STEPS = 12


def kannala_brandt_distort(theta_rad: FloatArray, k: FloatArray) -> FloatArray:
    """Return the distorted angle theta_d of the equidistant (Kannala-Brandt) model.

    Args:
        theta_rad: angles between ray and optical axis, rad (any shape).
        k: (k1, k2, k3, k4).

    Returns:
        theta_d, rad (same shape); the image radius is f * theta_d.
    """
    t2 = np.square(theta_rad)
    # theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)
    return np.asarray(theta_rad * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3])))))


def _kb_derivative(theta_rad: FloatArray, k: FloatArray) -> FloatArray:
    t2 = np.square(theta_rad)
    # d theta_d / d theta = 1 + 3 k1 theta^2 + 5 k2 theta^4 + 7 k3 theta^6 + 9 k4 theta^8
    return np.asarray(
        1.0 + t2 * (3 * k[0] + t2 * (5 * k[1] + t2 * (7 * k[2] + t2 * 9 * k[3])))
    )


def kannala_brandt_max_angle(k: FloatArray) -> float:
    """Return the largest off-axis angle (rad, <= pi) up to which theta_d is increasing.

    Beyond it the polynomial folds back and pixels no longer map to unique rays.
    """
    theta = np.linspace(0.0, np.pi, 4001)
    bad = np.nonzero(_kb_derivative(theta, np.asarray(k, dtype=float)) <= 0.0)[0]
    return float(theta[bad[0] - 1]) if bad.size else float(np.pi)


def kannala_brandt_undistort(
    theta_d_rad: FloatArray, k: FloatArray, max_angle_rad: float | None = None
) -> FloatArray:
    """Invert theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8) for theta (vectorised).

    Args:
        theta_d_rad: distorted angles (image radius / focal length), rad, any shape.
        k: (k1, k2, k3, k4).
        max_angle_rad: the model's valid range, rad (default: `kannala_brandt_max_angle`).

    Returns:
        theta, rad; NaN where theta_d lies beyond the model's valid range.
    """
    k = np.asarray(k, dtype=float)
    if max_angle_rad is None:
        max_angle_rad = kannala_brandt_max_angle(k)
    theta_d = np.asarray(theta_d_rad, dtype=float)
    theta = np.minimum(np.maximum(theta_d, 0.0), max_angle_rad)
    for _ in range(_NEWTON_STEPS):
        step = (kannala_brandt_distort(theta, k) - theta_d) / _kb_derivative(theta, k)
        theta = np.minimum(np.maximum(theta - step, 0.0), max_angle_rad)
        # Quadratic convergence: once the step is at float resolution we are done.
        if not np.any(np.abs(step) > 1e-13):
            break
    limit = float(kannala_brandt_distort(np.array(max_angle_rad), k))
    return np.where(theta_d <= limit * (1 + 1e-12), theta, np.nan)


@dataclass(frozen=True)
class CameraModel:
    """A calibrated camera built from ROS camera_info terms.

    Attributes:
        info: intrinsics; `distortion_model` picks the lens model.
    """

    info: CameraInfo
    _max_angle_rad: float = field(init=False, repr=False, compare=False, default=np.pi)

    def __post_init__(self) -> None:
        if self.info.distortion_model not in _MODELS:
            raise CameraModelError(f"unknown distortion model {self.info.distortion_model!r}")
        if self.fisheye:
            if self.D.size < 4:
                raise CameraModelError(f"equidistant needs 4 coefficients, got {self.D.size}")
            object.__setattr__(self, "_max_angle_rad", kannala_brandt_max_angle(self.D[:4]))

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
        return np.asarray(self.info.D, dtype=float).reshape(-1)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height), px."""
        return self.info.width, self.info.height

    @property
    def max_angle_rad(self) -> float:
        """Largest off-axis ray angle the model maps one-to-one, rad (pi/2 for pinholes)."""
        return self._max_angle_rad if self.fisheye else 0.5 * np.pi

    def project(self, points_cam: FloatArray) -> FloatArray:
        """Project Nx3 points in the optical frame to Nx2 pixels.

        Args:
            points_cam: points, m, optical frame.

        Returns:
            Pixels (OpenCV convention). Pinhole: rows with z <= 0 are NaN. Fisheye: rows
            further off axis than `max_angle_rad` (which may exceed 90 deg) are NaN.
        """
        pts = np.asarray(points_cam, dtype=float).reshape(-1, 3)
        if self.fisheye:
            return self._project_fisheye(pts)
        out = np.full((pts.shape[0], 2), np.nan)
        front = pts[:, 2] > 1e-9
        if not np.any(front):
            return out
        img, _ = cv2.projectPoints(pts[front].reshape(-1, 1, 3), _ZERO3, _ZERO3, self.K, self.D)
        out[front] = img.reshape(-1, 2)
        return out

    def _project_fisheye(self, pts: FloatArray) -> FloatArray:
        # Few numpy calls: the callers (tag corners, edge points) pass small arrays.
        x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
        rho = np.hypot(x, y)
        theta = np.arctan2(rho, z)
        # theta_d / rho off the axis (rows near it are overwritten below).
        scale = kannala_brandt_distort(theta, self.D[:4])
        scale /= np.maximum(rho, 1e-300)
        on_axis = rho <= 1e-15
        if on_axis.any():
            # On the axis theta_d / rho -> 1 / z.
            scale[on_axis] = 1.0 / np.maximum(z[on_axis], 1e-15)
        K = self.K
        out = np.empty((pts.shape[0], 2))
        yd = y * scale
        out[:, 0] = K[0, 0] * (x * scale) + K[0, 1] * yd + K[0, 2]
        out[:, 1] = K[1, 1] * yd + K[1, 2]
        # Beyond the lens' field (or NaN input): no pixel.
        out[~(theta <= self._max_angle_rad)] = np.nan
        return out

    def ideal_to_raw(self, ideal_px: FloatArray) -> FloatArray:
        """Map Nx2 ideal pixels (a distortion-free camera with this K) to raw pixels.

        Args:
            ideal_px: ideal pixels, OpenCV convention.

        Returns:
            Nx2 raw pixels (NaN where the lens does not image the ray).
        """
        x, y = self._distorted_normalized(ideal_px)  # K^-1 of ideal pixels: x/z, y/z
        return self.project(np.column_stack([x, y, np.ones(x.size)]))

    def ideal_to_raw_jacobian(self, ideal_px: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Map Nx2 ideal pixels to raw pixels, with the lens Jacobian at each point.

        The refiner fits tag edges in ideal pixels (where they are straight) but measures
        them in raw pixels: the Jacobian carries directions and small offsets between the
        two. Closed form for the fisheye; forward differences (0.5 px) for pinholes.

        Args:
            ideal_px: ideal pixels, OpenCV convention.

        Returns:
            (Nx2 raw pixels, N x 2 x 2 Jacobians d raw / d ideal); NaN where not imaged.
        """
        px = np.asarray(ideal_px, dtype=float).reshape(-1, 2)
        if not self.fisheye:
            h = 0.5
            step = np.array([[h, 0.0], [0.0, h]])
            raw = self.ideal_to_raw(np.vstack([px, px + step[0], px + step[1]]))
            n = px.shape[0]
            base = raw[:n]
            jac = np.stack([raw[n:2 * n] - base, raw[2 * n:] - base], axis=-1) / h
            return base, jac
        K = self.K
        fx, fy, skew = K[0, 0], K[1, 1], K[0, 1]
        x, y = self._distorted_normalized(px)
        r2 = x * x + y * y
        r = np.sqrt(r2)
        theta = np.arctan(r)
        k = self.D[:4]
        theta_d = kannala_brandt_distort(theta, k)
        small = r < 1e-9
        safe_r = np.where(small, 1.0, r)
        # (xd, yd) = s(r) (x, y) with s = theta_d(theta(r)) / r, theta = atan r.
        scale = np.where(small, 1.0, theta_d / safe_r)
        # d(xd, yd)/d(x, y) = s I + (ds/dr / r) (x, y)(x, y)^T,
        # ds/dr = (theta_d'(theta) r / (1 + r^2) - theta_d) / r^2.
        ds_dr = (_kb_derivative(theta, k) * safe_r / (1.0 + r2) - theta_d) / (safe_r * safe_r)
        radial = np.where(small, 0.0, ds_dr / safe_r)
        m_xx, m_xy, m_yy = scale + radial * x * x, radial * x * y, scale + radial * y * y
        xd, yd = x * scale, y * scale
        raw = np.empty((px.shape[0], 2))
        raw[:, 0] = fx * xd + skew * yd + K[0, 2]
        raw[:, 1] = fy * yd + K[1, 2]
        # J = A M A^-1 with A = [[fx, skew], [0, fy]] (normalized -> pixels), written out.
        jac = np.empty((px.shape[0], 2, 2))
        if skew == 0.0:
            jac[:, 0, 0] = m_xx
            jac[:, 0, 1] = (fx / fy) * m_xy
            jac[:, 1, 0] = (fy / fx) * m_xy
            jac[:, 1, 1] = m_yy
        else:
            jac[:, 0, 0] = m_xx + (skew / fx) * m_xy
            jac[:, 0, 1] = (fx * m_xy + skew * (m_yy - m_xx) - (skew * skew / fx) * m_xy) / fy
            jac[:, 1, 0] = (fy / fx) * m_xy
            jac[:, 1, 1] = m_yy - (skew / fx) * m_xy
        bad = theta > self._max_angle_rad
        raw[bad] = np.nan
        jac[bad] = np.nan
        return raw, jac

    def _distorted_normalized(self, pixels: FloatArray) -> tuple[FloatArray, FloatArray]:
        px = np.asarray(pixels, dtype=float).reshape(-1, 2)
        K = self.K
        yd = (px[:, 1] - K[1, 2]) / K[1, 1]
        xd = (px[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        return xd, yd

    def unproject(self, pixels: FloatArray) -> FloatArray:
        """Map Nx2 raw pixels to Nx3 unit rays in the optical frame.

        The fisheye inverse works up to the lens edge, beyond 90 degrees off axis
        (Newton on the Kannala-Brandt polynomial); pixels outside the model's valid
        range give NaN rows.

        Args:
            pixels: raw (distorted) pixels, OpenCV convention.

        Returns:
            Unit rays, optical frame.
        """
        px = np.asarray(pixels, dtype=float).reshape(-1, 2)
        if px.shape[0] == 0:
            return np.zeros((0, 3))
        if not self.fisheye:
            xy = self._undistort_pinhole(px)
            rays = np.column_stack([xy, np.ones(len(xy))])
            return rays / np.linalg.norm(rays, axis=1, keepdims=True)
        xd, yd = self._distorted_normalized(px)
        theta_d = np.hypot(xd, yd)
        theta = kannala_brandt_undistort(theta_d, self.D[:4], self._max_angle_rad)
        sin_over = np.where(theta_d > 1e-15, np.sin(theta) / np.where(theta_d > 1e-15,
                                                                     theta_d, 1.0), 1.0)
        return np.column_stack([xd * sin_over, yd * sin_over, np.cos(theta)])

    def _undistort_pinhole(self, px: FloatArray) -> FloatArray:
        # Tight criteria: OpenCV's default 5 iterations leave visible error at the edge.
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
        und = cv2.undistortPoints(px.reshape(-1, 1, 2), self.K, self.D, None, None, None,
                                  criteria)
        return np.asarray(und, dtype=float).reshape(-1, 2)

    def undistort_points(self, pixels: FloatArray) -> FloatArray:
        """Map Nx2 raw pixels to Nx2 normalized image coordinates (x/z, y/z).

        Only rays in front of the camera have such coordinates: fisheye pixels 90 degrees
        or more off axis give NaN rows (use `unproject` for those).

        Args:
            pixels: raw (distorted) pixels.

        Returns:
            Normalized, undistorted coordinates.
        """
        px = np.asarray(pixels, dtype=float).reshape(-1, 2)
        if px.shape[0] == 0:
            return np.zeros((0, 2))
        if not self.fisheye:
            return self._undistort_pinhole(px)
        rays = self.unproject(px)
        z = rays[:, 2:3]
        return np.where(z > 1e-12, rays[:, :2] / np.where(z > 1e-12, z, 1.0), np.nan)

    def undistort_corners(self, corners_px: FloatArray) -> FloatArray:
        """Map tag corners (4x2 or Nx4x2 raw pixels) to ideal pinhole pixels with the same K.

        Args:
            corners_px: raw pixels.

        Returns:
            Same shape: where the corners would be seen by a distortion-free camera with
            this K (NaN for fisheye rays at or beyond 90 degrees).
        """
        shape = np.shape(corners_px)
        xy = self.undistort_points(np.asarray(corners_px, dtype=float).reshape(-1, 2))
        K = self.K
        u = K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2]
        v = K[1, 1] * xy[:, 1] + K[1, 2]
        return np.column_stack([u, v]).reshape(shape)

    def to_gtsam(self) -> Any:
        """Return the gtsam calibration for projection factors.

        Returns:
            `gtsam.Cal3Fisheye` (fx, fy, skew, u0, v0, k1..k4) for `equidistant`;
            `gtsam.Cal3DS2` (fx, fy, skew, u0, v0, k1, k2, p1, p2) for `plumb_bob` and
            `rational_polynomial` lenses whose extra terms are zero.

        Raises:
            CameraModelError: if the lens uses terms gtsam's Cal3DS2 lacks (k3 and the
                rational k4..k6): silently dropping them would bias every factor.
        """
        K = self.K
        fx, fy, skew, u0, v0 = K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]
        if self.fisheye:
            return gtsam.Cal3Fisheye(fx, fy, skew, u0, v0, *self.D[:4])
        # A short plumb_bob list means the missing terms are zero.
        D = np.zeros(max(5, self.D.size))
        D[: self.D.size] = self.D
        extra = D[4:]
        # Exactly zero or refused: a dropped k3 of 1e-4 still moves image-edge corners.
        if np.any(extra != 0.0):
            raise CameraModelError(
                f"{self.info.distortion_model} with k3..k6 = {extra.tolist()} has no gtsam "
                "Cal3DS2 equivalent (Cal3DS2 models k1, k2, p1, p2 only)"
            )
        return gtsam.Cal3DS2(fx, fy, skew, u0, v0, D[0], D[1], D[2], D[3])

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


def plane_homography(K: FloatArray, R_cam_map: FloatArray, t_cam_map_m: FloatArray,
                     height_m: float = 0.0) -> FloatArray:
    """Return the 3x3 homography taking (x, y, 1) on the map plane z = height to ideal pixels.

    Args:
        K: 3x3 intrinsic matrix, px.
        R_cam_map, t_cam_map_m: the camera's pose, X_cam = R_cam_map X_map + t_cam_map (m).
        height_m: height of the plane above map z = 0, m.

    Returns:
        H with p ~ H (x, y, 1) (ideal pixels, OpenCV convention), scaled to H[2, 2] = 1.
    """
    R = np.asarray(R_cam_map, dtype=float)
    # X_cam = x r1 + y r2 + (h r3 + t): the plane's points are a 2-D linear family.
    columns = np.column_stack([R[:, 0], R[:, 1], height_m * R[:, 2]
                               + np.asarray(t_cam_map_m, dtype=float).reshape(3)])
    H: FloatArray = np.asarray(K, dtype=float) @ columns
    return H / H[2, 2]
