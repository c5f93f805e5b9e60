"""Per-pixel camera rays through the lens, valid to the edge of a fisheye's field.

`tags.camera.CameraModel` projects through OpenCV, whose fisheye calls stop at 90 degrees
off-axis (points with z <= 0 are dropped, `undistortPoints` folds rays back). A 160 degree
lens on a 16:9 sensor sees past 90 degrees in its corners, so the renderer carries its own
Kannala-Brandt forward map and a vectorised Newton inverse here, written on field angle
theta rather than on x/z so that nothing breaks at or beyond 90 degrees.

Pixels follow the OpenCV convention (centre of the top-left pixel at (0, 0)); rays are
unit vectors in the camera optical frame (z forward, x right, y down).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tags.camera import CameraModel
from tags.types import FloatArray
from tools.errors import ToolError

__all__ = ["LensField", "lens_field", "pixel_grid", "project_rays", "unproject_pixels"]

F32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]

_NEWTON_ITERATIONS = 12


@dataclass(frozen=True)
class LensField:
    """The usable field of a lens: where its distortion polynomial is still one-to-one.

    Attributes:
        max_theta_rad: largest field angle (from the optical axis) the lens images, rad.
        max_theta_d: the distorted radius (normalized, theta_d) at `max_theta_rad`.
    """

    max_theta_rad: float
    max_theta_d: float


def _theta_d(theta: FloatArray, D: FloatArray) -> FloatArray:
    # Kannala-Brandt (OpenCV fisheye): theta_d = theta (1 + k1 t^2 + k2 t^4 + k3 t^6 + k4 t^8).
    t2 = theta * theta
    return np.asarray(theta * (1.0 + t2 * (D[0] + t2 * (D[1] + t2 * (D[2] + t2 * D[3])))))


def _dtheta_d(theta: FloatArray, D: FloatArray) -> FloatArray:
    # d theta_d / d theta = 1 + 3 k1 t^2 + 5 k2 t^4 + 7 k3 t^6 + 9 k4 t^8.
    t2 = theta * theta
    return np.asarray(1.0 + t2 * (3 * D[0] + t2 * (5 * D[1] + t2 * (7 * D[2] + t2 * 9 * D[3]))))


def lens_field(camera: CameraModel, max_field_angle_rad: float) -> LensField:
    """Return the lens' usable field: up to `max_field_angle_rad` and while monotonic.

    Args:
        camera: the calibrated lens.
        max_field_angle_rad: the lens' design half field of view (80 deg for a 160 deg
            lens), rad; a pinhole is further capped just short of 90 deg.

    Raises:
        ToolError: if the angle is not positive.
    """
    if not 0.0 < max_field_angle_rad < math.pi:
        raise ToolError(f"max_field_angle_rad must be in (0, pi), got {max_field_angle_rad}")
    if not camera.fisheye:
        theta = min(max_field_angle_rad, math.radians(89.0))
        return LensField(theta, math.tan(theta))
    D = camera.D.reshape(-1)[:4]
    # A fitted polynomial may turn over before the design angle; past that point two
    # field angles share a pixel, so the usable field ends where the slope vanishes.
    thetas = np.linspace(0.0, max_field_angle_rad, 4001)
    slope = _dtheta_d(thetas, D)
    bad = np.nonzero(slope <= 1e-6)[0]
    theta_max = float(thetas[bad[0] - 1]) if bad.size else max_field_angle_rad
    return LensField(theta_max, float(_theta_d(np.array([theta_max]), D)[0]))


def pixel_grid(width: int, height: int) -> F32Array:
    """Return the (H, W, 2) pixel-centre coordinates (u, v) in the OpenCV convention."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    return np.stack([u, v], axis=-1).astype(np.float32)


def unproject_pixels(
    camera: CameraModel, pixels: FloatArray, field: LensField
) -> tuple[FloatArray, BoolArray]:
    """Map Nx2 raw pixels to Nx3 unit rays in the optical frame, past 90 deg for a fisheye.

    Args:
        camera: the calibrated lens.
        pixels: (N, 2) pixel coordinates (OpenCV convention), px.
        field: the usable field (see `lens_field`).

    Returns:
        (rays, valid): (N, 3) float64 unit rays and an (N,) mask, False where the pixel
        lies outside the lens' image circle (its ray is then undefined, set to +z).
    """
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if not camera.fisheye:
        rays = camera.unproject(px) if len(px) else np.zeros((0, 3))
        cos_limit = math.cos(field.max_theta_rad)
        valid = np.isfinite(rays).all(axis=1) & (rays[:, 2] >= cos_limit)
        rays[~valid] = (0.0, 0.0, 1.0)
        return rays, valid
    K = camera.K
    D = camera.D.reshape(-1)[:4]
    # Invert u = fx (x' + alpha y') + cx, v = fy y' + cy (K[0, 1] = fx alpha).
    yd = (px[:, 1] - K[1, 2]) / K[1, 1]
    xd = (px[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    theta_d = np.hypot(xd, yd)
    valid = theta_d <= field.max_theta_d
    # Newton on theta_d(theta) = target; theta_d is monotonic on the usable field, so the
    # start theta = theta_d converges quadratically (12 steps reach 1e-15 at the edge).
    target = np.minimum(theta_d, field.max_theta_d)
    theta = target.copy()
    for _ in range(_NEWTON_ITERATIONS):
        theta -= (_theta_d(theta, D) - target) / _dtheta_d(theta, D)
        np.clip(theta, 0.0, field.max_theta_rad, out=theta)
    # The ray leaves at field angle theta in the azimuth of the distorted point.
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(theta_d > 1e-12, np.sin(theta) / theta_d, 1.0)
    rays = np.column_stack([xd * scale, yd * scale, np.cos(theta)])
    rays[~valid] = (0.0, 0.0, 1.0)
    return rays, valid


def project_rays(camera: CameraModel, directions_cam: FloatArray) -> FloatArray:
    """Project Nx3 directions (or points) in the optical frame to Nx2 pixels, any angle.

    Unlike `CameraModel.project`, a fisheye maps points beyond 90 deg off-axis too (the
    field angle is atan2(r, z)); a pinhole still returns NaN for z <= 0.

    Args:
        camera: the calibrated lens.
        directions_cam: (N, 3) directions or points, optical frame.

    Returns:
        (N, 2) pixels, OpenCV convention.
    """
    d = np.asarray(directions_cam, dtype=np.float64).reshape(-1, 3)
    if not camera.fisheye:
        return camera.project(d)
    K = camera.K
    D = camera.D.reshape(-1)[:4]
    r = np.hypot(d[:, 0], d[:, 1])
    theta = np.arctan2(r, d[:, 2])
    theta_d = _theta_d(theta, D)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(r > 1e-12, theta_d / r, 1.0 / np.maximum(np.abs(d[:, 2]), 1e-300))
    xd, yd = d[:, 0] * scale, d[:, 1] * scale
    return np.column_stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]])
