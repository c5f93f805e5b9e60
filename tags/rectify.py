"""Perspective views of a wide-angle image: remap tables built once, corners mapped back.

Tags far off-axis on a 160-degree fisheye are bent and squeezed so much that a quad
detector on the raw image rejects them; rendered into a virtual pinhole camera looking
toward them their edges are straight again. A `PerspectiveView` holds that virtual
camera (rotation and intrinsics) and its remap tables, computed once, and maps pixels
between the view and the raw image through the real lens model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from tags.camera import CameraModel
from tags.types import FloatArray, Image, Mat3

__all__ = ["PerspectiveView", "make_perspective_view", "rotation_cam_view"]

F32Array = npt.NDArray[np.float32]


def rotation_cam_view(yaw_rad: float, pitch_rad: float = 0.0) -> Mat3:
    """Return R_cam_view of a virtual camera turned by yaw (about optical y, + to the right)
    then pitch (about its x, + down), sharing the real camera's centre.

    Args:
        yaw_rad: turn toward +x (image right), rad.
        pitch_rad: turn toward +y (image down), rad.
    """
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    R_yaw = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    R_pitch = np.array([[1.0, 0.0, 0.0], [0.0, cp, sp], [0.0, -sp, cp]])
    return np.asarray(R_yaw @ R_pitch)


@dataclass(frozen=True)
class PerspectiveView:
    """A virtual pinhole camera at the real camera's centre, with its remap tables.

    Attributes:
        name: label for stats and drawings.
        R_cam_view: rotation of the view's optical frame in the real optical frame.
        K_view: 3x3 intrinsics of the view, px.
        map_x, map_y: float32 HxW raw-image coordinates of every view pixel (-1 outside).
    """

    name: str
    R_cam_view: Mat3
    K_view: Mat3
    map_x: F32Array
    map_y: F32Array

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the view, px."""
        return int(self.map_x.shape[1]), int(self.map_x.shape[0])

    def render(self, image: Image, box: tuple[int, int, int, int] | None = None) -> Image:
        """Remap the raw image into the view, or into a box (x0, y0, x1, y1) of it."""
        if box is None:
            mx, my = self.map_x, self.map_y
        else:
            x0, y0, x1, y1 = box
            mx, my = self.map_x[y0:y1, x0:x1], self.map_y[y0:y1, x0:x1]
        return np.asarray(cv2.remap(image, mx, my, cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=0))

    def view_to_raw(self, camera: CameraModel, pixels_view: FloatArray) -> FloatArray:
        """Map Nx2 view pixels to raw pixels through the real lens."""
        px = np.asarray(pixels_view, dtype=float).reshape(-1, 2)
        rays_view = np.column_stack([px, np.ones(len(px))]) @ np.linalg.inv(self.K_view).T
        return camera.project(rays_view @ self.R_cam_view.T)

    def raw_to_view(self, camera: CameraModel, pixels_raw: FloatArray) -> FloatArray:
        """Map Nx2 raw pixels to view pixels (NaN for rays behind the view)."""
        return self.rays_to_view(camera.unproject(pixels_raw))

    def rays_to_view(self, rays_cam: FloatArray) -> FloatArray:
        """Map Nx3 directions in the real optical frame to view pixels (NaN behind)."""
        rays_view = np.asarray(rays_cam, dtype=float).reshape(-1, 3) @ self.R_cam_view
        z = rays_view[:, 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = np.where(z > 1e-6, rays_view[:, :2] / z, np.nan)
        return np.asarray(xy @ self.K_view[:2, :2].T + self.K_view[:2, 2])


def make_perspective_view(
    camera: CameraModel, name: str, yaw_rad: float, pitch_rad: float,
    hfov_rad: float, vfov_rad: float, focal_px: float,
) -> PerspectiveView:
    """Build a perspective view of the camera and its remap tables (computed here, once).

    Args:
        camera: the real (raw) lens.
        name: label.
        yaw_rad, pitch_rad: view direction (see `rotation_cam_view`), rad.
        hfov_rad, vfov_rad: field of view of the virtual pinhole, rad (< pi).
        focal_px: its focal length, px; match the raw image's resolution there to
            neither lose nor invent detail.

    Returns:
        The view; pixels whose rays the lens does not image map to -1 (black).
    """
    width = max(8, round(2.0 * focal_px * math.tan(0.5 * hfov_rad)))
    height = max(8, round(2.0 * focal_px * math.tan(0.5 * vfov_rad)))
    K_view = np.array([[focal_px, 0.0, (width - 1) / 2.0],
                       [0.0, focal_px, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    R = rotation_cam_view(yaw_rad, pitch_rad)
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    rays_view = np.column_stack([(u.ravel() - K_view[0, 2]) / focal_px,
                                 (v.ravel() - K_view[1, 2]) / focal_px,
                                 np.ones(u.size)])
    raw = camera.project(rays_view @ R.T)
    raw = np.where(np.isfinite(raw), raw, -1.0)
    map_x = raw[:, 0].reshape(height, width).astype(np.float32)
    map_y = raw[:, 1].reshape(height, width).astype(np.float32)
    return PerspectiveView(name, R, K_view, map_x, map_y)
