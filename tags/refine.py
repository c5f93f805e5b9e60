"""Sub-pixel tag corners from the black square's edges, fitted where edges are straight.

Corner detectors (OpenCV's cornerSubPix) look at a window around each corner; on small
tags that window also holds the data cells' corners and the quiet zone's outer corner,
and the estimate drifts by a pixel or more. The square's *edges* carry far more
information: every pixel along them. So, as AprilTag does, sample the black-to-white step
across each edge at many points, locate it to sub-pixel precision, fit a line per edge and
intersect neighbours. The lines are fitted in undistorted (ideal pinhole) pixels, where a
fisheye's bent edges are straight again, and the corners are mapped back to raw pixels.
"""

from __future__ import annotations

import cv2
import numpy as np

from tags.camera import CameraModel
from tags.types import Corners, FloatArray, Image

__all__ = ["refine_corners_on_edges"]

# Profile across an edge, in cells of the tag: inside the 1-cell black border and the
# 1-cell white quiet zone, clear of the data cells and the background.
_PROFILE_HALF_CELLS = 0.7
_PROFILE_STEPS = 15


def _to_ideal(camera: CameraModel, raw_px: FloatArray) -> FloatArray:
    return camera.undistort_corners(raw_px)


def _to_raw(camera: CameraModel, ideal_px: FloatArray) -> FloatArray:
    K = camera.K
    pts = np.asarray(ideal_px, dtype=float).reshape(-1, 2)
    y = (pts[:, 1] - K[1, 2]) / K[1, 1]
    x = (pts[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return camera.project(np.column_stack([x, y, np.ones(len(x))]))


def _fit_line(points: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    if len(points) < 3:
        return None
    centre = points.mean(axis=0)
    # Total least squares: the line direction is the principal axis of the points.
    _, _, vt = np.linalg.svd(points - centre)
    return centre, vt[0]


def _intersect(a: tuple[FloatArray, FloatArray], b: tuple[FloatArray, FloatArray]
               ) -> FloatArray | None:
    (pa, da), (pb, db) = a, b
    # Solve pa + s da = pb + t db.
    M = np.column_stack([da, -db])
    if abs(np.linalg.det(M)) < 1e-9:
        return None
    s, _ = np.linalg.solve(M, pb - pa)
    return np.asarray(pa + s * da)


def refine_corners_on_edges(
    image: Image, corners_px: Corners, camera: CameraModel, cells: int = 8,
    iterations: int = 2,
) -> Corners | None:
    """Refine a tag's four corners from sub-pixel edge points (straight-line fits).

    Args:
        image: grey image, raw (distorted) pixels.
        corners_px: 4x2 initial corners, official order (TL, TR, BR, BL), raw pixels;
            good to about a third of a cell.
        camera: the lens, so that edges are fitted where they are straight.
        cells: black-square side in cells (8 for tag36h11).
        iterations: refinement passes (the second uses the first's corners).

    Returns:
        4x2 refined raw corners, or None if an edge could not be measured (the caller
        keeps its own estimate then).
    """
    gray = np.asarray(image)
    corners = np.asarray(corners_px, dtype=float).reshape(4, 2)
    for _ in range(iterations):
        refined = _refine_once(gray, corners, camera, cells)
        if refined is None:
            return None
        corners = refined
    return corners


def _refine_once(gray: Image, corners: Corners, camera: CameraModel, cells: int
                 ) -> Corners | None:
    ideal = _to_ideal(camera, corners)
    if not np.all(np.isfinite(ideal)):
        return None
    side_raw = float(np.mean(np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)))
    cell_raw = side_raw / cells
    samples_per_edge = int(np.clip(side_raw / 1.5, 6, 40))
    # Stay a cell away from the corners: the perpendicular there meets the other edge.
    t = np.linspace(1.0 / cells, 1.0 - 1.0 / cells, samples_per_edge)
    centre = ideal.mean(axis=0)
    lines = []
    for i in range(4):
        a, b = ideal[i], ideal[(i + 1) % 4]
        along_ideal = a + np.outer(t, b - a)
        # Points on the edge in raw pixels; the local raw normal from neighbours.
        along_raw = _to_raw(camera, along_ideal)
        if not np.all(np.isfinite(along_raw)):
            return None
        tangent = np.gradient(along_raw, axis=0)
        normal = np.column_stack([tangent[:, 1], -tangent[:, 0]])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        # Orient normals outward (black inside, white quiet zone outside).
        outward = along_raw - _to_raw(camera, centre[None, :])
        normal *= np.sign(np.sum(normal * outward, axis=1, keepdims=True))
        half = max(_PROFILE_HALF_CELLS * cell_raw, 1.0)
        offsets = np.linspace(-half, half, _PROFILE_STEPS)
        pts = along_raw[:, None, :] + offsets[None, :, None] * normal[:, None, :]
        xs = pts[..., 0].astype(np.float32)
        ys = pts[..., 1].astype(np.float32)
        profile = np.asarray(cv2.remap(gray, xs, ys, cv2.INTER_LINEAR,
                                       borderMode=cv2.BORDER_REPLICATE), dtype=float)
        edge = _step_positions(profile, offsets)
        good = np.isfinite(edge)
        if np.count_nonzero(good) < max(3, samples_per_edge // 3):
            return None
        edge_raw = along_raw[good] + edge[good, None] * normal[good]
        edge_ideal = _to_ideal(camera, edge_raw)
        edge_ideal = edge_ideal[np.all(np.isfinite(edge_ideal), axis=1)]
        line = _fit_line(edge_ideal)
        if line is None:
            return None
        lines.append(line)
    new_ideal = []
    for i in range(4):
        # Corner i joins edge i-1 (into it) and edge i (out of it).
        point = _intersect(lines[i - 1], lines[i])
        if point is None:
            return None
        new_ideal.append(point)
    raw = _to_raw(camera, np.array(new_ideal))
    if not np.all(np.isfinite(raw)):
        return None
    # A refinement that moves a corner by more than half a cell found something else.
    if np.max(np.linalg.norm(raw - corners, axis=1)) > 0.5 * cell_raw + 0.5:
        return None
    return np.asarray(raw)


def _step_positions(profile: FloatArray, offsets: FloatArray) -> FloatArray:
    """Return the sub-pixel offset of the dark-to-bright step in each profile row (NaN if
    the row has no clear step)."""
    n = profile.shape[1]
    third = max(n // 3, 1)
    dark = profile[:, :third].mean(axis=1)
    bright = profile[:, -third:].mean(axis=1)
    contrast = bright - dark
    mid = 0.5 * (dark + bright)
    above = profile > mid[:, None]
    out = np.full(profile.shape[0], np.nan)
    for row in range(profile.shape[0]):
        if contrast[row] < 10.0:
            continue
        # The last dark-side sample before the first bright one: linear interpolation
        # of the mid-level crossing.
        idx = np.nonzero(above[row])[0]
        if idx.size == 0 or idx[0] == 0:
            continue
        j = int(idx[0])
        # A clean step crosses once; more crossings mean noise or a neighbour edge.
        if np.count_nonzero(np.diff(above[row].astype(int)) != 0) > 1:
            continue
        v0, v1 = profile[row, j - 1], profile[row, j]
        frac = (mid[row] - v0) / (v1 - v0)
        out[row] = offsets[j - 1] + frac * (offsets[j] - offsets[j - 1])
    return out
