"""The water plane <-> image mapping of one frame: fits on reference lines, and the camera pose.

A tilted drone camera sees the water plane through a homography; a nadir one through a
similarity (the special case). Either is fitted to sub-pixel points measured on the
images of known map lines n . x = d: with G the pixel -> map homography, each point p
gives n . (G1 p, G2 p) - d G3 p = 0, linear in G's nine entries (solved by SVD on
Hartley-normalised pixels), then refined on the true point-to-line distances in pixels
(scipy least_squares). The markers sit on the deck above the water: where the lens is
known, the camera's pose (cv2.solvePnP on the fitted plane) carries them from their
plane to the map (`PlaneMap.to_map` at a height).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import cv2
import numpy as np
from scipy.optimize import least_squares

from tags.camera import plane_homography
from tags.types import FloatArray

__all__ = ["MappingModel", "PlaneMap", "fit_homography", "fit_similarity", "line_residual_px",
           "project"]


class MappingModel(str, Enum):
    """How the water plane maps to the image."""

    AUTO = "auto"  # per frame: the similarity unless the homography fits significantly better
    HOMOGRAPHY = "homography"  # any camera attitude
    SIMILARITY = "similarity"  # a nadir camera only


def project(H: FloatArray, points: FloatArray) -> FloatArray:
    """Return (N, 2) points mapped by the 3x3 homography H (with the perspective divide)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    mapped = pts @ H[:, :2].T + H[:, 2]
    out: FloatArray = mapped[:, :2] / mapped[:, 2:3]
    return out


def line_residual_px(G_map_px: FloatArray, points_px: FloatArray, normals_m: FloatArray,
                     offsets_m: FloatArray) -> FloatArray:
    """Return each point's signed distance (px) from the image of its map line.

    The map line l = (n, -d) images to l' = G^T l (G: pixel -> map), and the distance of
    p from it is l' . p / |l'_xy|.
    """
    lines_m = np.column_stack([normals_m, -np.asarray(offsets_m, dtype=float)])
    lines_px = lines_m @ G_map_px
    pts = np.asarray(points_px, dtype=float)
    out: FloatArray = ((lines_px[:, 0] * pts[:, 0] + lines_px[:, 1] * pts[:, 1] + lines_px[:, 2])
                       / np.hypot(lines_px[:, 0], lines_px[:, 1]))
    return out


def _normaliser(points_px: FloatArray) -> FloatArray:
    """Return T taking pixels to zero mean and unit RMS radius / sqrt(2) (Hartley)."""
    centre = points_px.mean(axis=0)
    spread = float(np.sqrt(np.mean(np.sum((points_px - centre) ** 2, axis=1)) / 2.0)) or 1.0
    return np.array([[1.0 / spread, 0.0, -centre[0] / spread],
                     [0.0, 1.0 / spread, -centre[1] / spread], [0.0, 0.0, 1.0]])


def fit_homography(points_px: FloatArray, normals_m: FloatArray, offsets_m: FloatArray,
                   circle_px: FloatArray | None, circle_m: FloatArray, circle_weight: float,
                   refine: bool = True) -> FloatArray:
    """Return the pixel -> map homography G from points on known lines (and the circle).

    Args:
        points_px: (N, 2) points on the lines' images, ideal px.
        normals_m, offsets_m: each point's map line n . x = d (n unit, m).
        circle_px, circle_m: the circle's measured centre (px; None: unseen) and map place.
        circle_weight: weight of the circle's two rows against one point's.
        refine: refine the linear solution on the pixel distances.

    Returns:
        G (3x3) with map ~ G (u, v, 1).
    """
    T = _normaliser(points_px)
    pts = np.column_stack([points_px, np.ones(len(points_px))]) @ T.T
    lines_m = np.column_stack([normals_m, -np.asarray(offsets_m, dtype=float)])
    # l^T G~ p~ = 0 is the row kron(l, p~) . vec(G~) (row-major vec).
    rows = [(lines_m[:, :, None] * pts[:, None, :]).reshape(-1, 9)]
    circle = None
    if circle_px is not None and np.all(np.isfinite(circle_px)):
        pc = T @ np.array([circle_px[0], circle_px[1], 1.0])
        cx, cy = (float(v) for v in circle_m)
        zero = np.zeros(3)
        rows.append(circle_weight * np.array([np.concatenate([pc, zero, -cx * pc]),
                                              np.concatenate([zero, pc, -cy * pc])]))
        circle = (np.asarray(circle_px, dtype=float), np.asarray(circle_m, dtype=float))
    _, _, vt = np.linalg.svd(np.vstack(rows), full_matrices=False)
    G_norm = vt[-1].reshape(3, 3)
    G_norm = G_norm / G_norm[2, 2]
    if refine:
        G_norm = _refine(G_norm, T, points_px, lines_m, circle, circle_weight)
    G: FloatArray = G_norm @ T
    out: FloatArray = G / G[2, 2]
    return out


def _refine(G_norm: FloatArray, T: FloatArray, points_px: FloatArray, lines_m: FloatArray,
            circle: tuple[FloatArray, FloatArray] | None, circle_weight: float) -> FloatArray:
    """Minimise the point-to-line distances (px) and the circle's miss over G~ (G~33 = 1)."""
    pts = np.column_stack([points_px, np.ones(len(points_px))])

    def residuals(params: FloatArray) -> FloatArray:
        G = np.append(params, 1.0).reshape(3, 3) @ T
        lines_px = lines_m @ G
        r: FloatArray = (np.sum(lines_px * pts, axis=1)
                         / np.hypot(lines_px[:, 0], lines_px[:, 1]))
        if circle is None:
            return r
        H: FloatArray = np.asarray(np.linalg.inv(G), dtype=float)
        miss = project(H, circle[1])[0] - circle[0]
        out: FloatArray = np.concatenate([r, circle_weight * miss])
        return out

    solution = least_squares(residuals, G_norm.reshape(-1)[:8], method="lm", xtol=1e-10,
                             ftol=1e-10, max_nfev=200)
    out: FloatArray = np.append(solution.x, 1.0).reshape(3, 3)
    return out


def fit_similarity(points_px: FloatArray, normals_m: FloatArray, offsets_m: FloatArray,
                   circle_px: FloatArray | None, circle_m: FloatArray, circle_weight: float,
                   mirrored: bool) -> FloatArray:
    """Return the pixel -> map similarity (as a 3x3 G) from points on known lines.

    Mirrored (a view from above): B = [[a, b, tx], [b, -a, ty]], and each sample gives
    n . (B u) = d, linear in (a, b, tx, ty):
    a (nx u - ny v) + b (nx v + ny u) + nx tx + ny ty = d. Not mirrored:
    B = [[a, -b, tx], [b, a, ty]] and a (nx u + ny v) + b (ny u - nx v) + ... = d.
    The circle adds B u_c = c (two rows). Right for a nadir camera only.
    """
    u, v = points_px[:, 0], points_px[:, 1]
    nx, ny = normals_m[:, 0], normals_m[:, 1]
    if mirrored:
        rows = [np.column_stack([nx * u - ny * v, nx * v + ny * u, nx, ny])]
    else:
        rows = [np.column_stack([nx * u + ny * v, ny * u - nx * v, nx, ny])]
    rhs = [np.asarray(offsets_m, dtype=float)]
    if circle_px is not None and np.all(np.isfinite(circle_px)):
        cu, cv_ = float(circle_px[0]), float(circle_px[1])
        circle_rows = (np.array([[cu, cv_, 1.0, 0.0], [-cv_, cu, 0.0, 1.0]]) if mirrored
                       else np.array([[cu, -cv_, 1.0, 0.0], [cv_, cu, 0.0, 1.0]]))
        rows.append(circle_weight * circle_rows)
        rhs.append(circle_weight * np.asarray(circle_m, dtype=float))
    params, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)
    a, b, tx, ty = (float(p) for p in params)
    B = (np.array([[a, b, tx], [b, -a, ty]]) if mirrored
         else np.array([[a, -b, tx], [b, a, ty]]))
    out: FloatArray = np.vstack([B, [0.0, 0.0, 1.0]])
    return out


@dataclass(frozen=True)
class PlaneMap:
    """One frame's mapping: water plane <-> ideal pixels, and the camera pose if known.

    Attributes:
        H_px_map: map (x, y, 1) on the water -> ideal px homography.
        R_cam_map, t_cam_map_m: the camera's pose (X_cam = R X_map + t, m), or None
            without a known lens (then every height maps as the water plane).
        K: the intrinsics the pose belongs to (None with it).
    """

    H_px_map: FloatArray
    R_cam_map: FloatArray | None = None
    t_cam_map_m: FloatArray | None = None
    K: FloatArray | None = None

    @classmethod
    def from_fit(cls, H_px_map: FloatArray, K: FloatArray | None,
                 reference_m: FloatArray) -> PlaneMap:
        """Return the mapping, with the camera pose solved from H when K is known.

        The pose is cv2.solvePnP (IPPE, planar) on reference points of the water plane
        and their images under H.

        Args:
            H_px_map: the fitted water-plane homography.
            K: the camera's intrinsics (None: no pose).
            reference_m: (N >= 4, 2) points on the water plane spanning the references, m.
        """
        if K is None:
            return cls(H_px_map)
        image_px = project(H_px_map, reference_m)
        object_m = np.column_stack([reference_m, np.zeros(len(reference_m))])
        ok, rvec, tvec = cv2.solvePnP(object_m.astype(np.float64), image_px.astype(np.float64),
                                      np.asarray(K, dtype=float), None,
                                      flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            return cls(H_px_map)
        R, _ = cv2.Rodrigues(rvec)
        return cls(H_px_map, np.asarray(R, dtype=float), np.asarray(tvec, dtype=float).reshape(3),
                   np.asarray(K, dtype=float))

    def homography(self, height_m: float = 0.0) -> FloatArray:
        """Return the map (x, y, 1) on the plane z = height_m -> ideal px homography.

        H_h = H (H0_pose^-1 H_h,pose): the pose's own parallax from the deck plane to the
        water plane, then the fitted water-plane homography (exact at height 0).
        """
        if (height_m == 0.0 or self.R_cam_map is None or self.t_cam_map_m is None
                or self.K is None):
            return self.H_px_map
        water = plane_homography(self.K, self.R_cam_map, self.t_cam_map_m, 0.0)
        deck = plane_homography(self.K, self.R_cam_map, self.t_cam_map_m, height_m)
        out: FloatArray = self.H_px_map @ np.linalg.solve(water, deck)
        return out

    def to_map(self, points_px: FloatArray, height_m: float = 0.0) -> FloatArray:
        """Return (N, 2) map points (m) on the plane z = height_m seen at ideal pixels."""
        G: FloatArray = np.asarray(np.linalg.inv(self.homography(height_m)), dtype=float)
        return project(G, points_px)

    def to_image(self, points_m: FloatArray, height_m: float = 0.0) -> FloatArray:
        """Return (N, 2) ideal pixels of map points on the plane z = height_m."""
        return project(self.homography(height_m), points_m)

    def px_per_m(self, point_m: FloatArray) -> float:
        """Return the local scale of the water plane's image at a map point, px/m."""
        p = np.asarray(point_m, dtype=float).reshape(1, 2)
        step = 0.01
        du = project(self.H_px_map, p + np.array([step, 0.0])) - project(self.H_px_map, p)
        dv = project(self.H_px_map, p + np.array([0.0, step])) - project(self.H_px_map, p)
        return math.sqrt(abs(float(du[0, 0] * dv[0, 1] - du[0, 1] * dv[0, 0]))) / step
