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


# Largest edge bow (raw px) for which the edges are fitted as straight lines in raw
# pixels, skipping the lens round trips (most tags that are small or near the axis).
_MAX_SAGITTA_PX = 0.02


def _edges_bend(camera: CameraModel, corners: Corners) -> bool:
    """True when the lens bows the tag's edges by more than `_MAX_SAGITTA_PX`."""
    ideal = camera.undistort_corners(corners)
    if not np.all(np.isfinite(ideal)):
        return True
    mid_ideal = 0.5 * (ideal + np.roll(ideal, -1, axis=0))
    mid_raw = _to_raw(camera, mid_ideal)
    chord_mid = 0.5 * (corners + np.roll(corners, -1, axis=0))
    return bool(np.max(np.linalg.norm(mid_raw - chord_mid, axis=1)) > _MAX_SAGITTA_PX)


def _to_ideal(camera: CameraModel | None, raw_px: FloatArray) -> FloatArray:
    if camera is None:
        return np.asarray(raw_px, dtype=float).reshape(np.shape(raw_px))
    return camera.undistort_corners(raw_px)


def _to_raw(camera: CameraModel | None, ideal_px: FloatArray) -> FloatArray:
    if camera is None:
        return np.asarray(ideal_px, dtype=float).reshape(-1, 2)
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
    iterations: int = 2, converged_px: float = 0.2, gamma: float = 2.2,
) -> Corners | None:
    """Refine a tag's four corners from sub-pixel edge points (straight-line fits).

    Args:
        image: grey image, raw (distorted) pixels.
        corners_px: 4x2 initial corners, official order (TL, TR, BR, BL), raw pixels;
            good to about a third of a cell.
        camera: the lens, so that edges are fitted where they are straight.
        cells: black-square side in cells (8 for tag36h11).
        iterations: most refinement passes (each starts from the last one's corners).
        converged_px: stop once no corner moves more than this, px.
        gamma: the camera's tone curve (encoded = linear^(1/gamma)); edges are located
            at the half-way level in linear light, since blur mixes light linearly (on
            gamma-encoded values the half-way crossing shifts into the black square).

    Returns:
        4x2 refined raw corners, or None if an edge could not be measured (the caller
        keeps its own estimate then).
    """
    gray = np.asarray(image)
    corners = np.asarray(corners_px, dtype=float).reshape(4, 2)
    lens: CameraModel | None = camera if _edges_bend(camera, corners) else None
    for _ in range(iterations):
        refined = _refine_once(gray, corners, lens, cells, gamma)
        if refined is None:
            return None
        moved_px = float(np.max(np.linalg.norm(refined - corners, axis=1)))
        corners = refined
        if moved_px < converged_px:
            break
    return corners


def _refine_once(gray: Image, corners: Corners, camera: CameraModel | None, cells: int,
                 gamma: float) -> Corners | None:
    """One pass; `camera` None fits lines in raw pixels (edges straight enough)."""
    ideal = _to_ideal(camera, corners)
    if not np.all(np.isfinite(ideal)):
        return None
    side_raw = float(np.mean(np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)))
    cell_raw = side_raw / cells
    n = int(np.clip(side_raw / 1.5, 6, 40))
    # Stay a cell away from the corners: the perpendicular there meets the other edge.
    t = np.linspace(1.0 / cells, 1.0 - 1.0 / cells, n)
    starts, ends = ideal, np.roll(ideal, -1, axis=0)
    along_ideal = starts[:, None, :] + t[None, :, None] * (ends - starts)[:, None, :]
    # Edge points in raw pixels (all four edges in one call), plus the tag centre.
    mapped = _to_raw(camera, np.vstack([along_ideal.reshape(-1, 2), ideal.mean(axis=0)]))
    if not np.all(np.isfinite(mapped)):
        return None
    along_raw = mapped[:-1].reshape(4, n, 2)
    centre_raw = mapped[-1]
    tangent = np.asarray(np.gradient(along_raw, axis=1))
    normal = np.stack([tangent[..., 1], -tangent[..., 0]], axis=-1)
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    # Orient normals outward (black border inside, white quiet zone outside).
    normal *= np.sign(np.sum(normal * (along_raw - centre_raw), axis=-1, keepdims=True))
    half = max(_PROFILE_HALF_CELLS * cell_raw, 1.0)
    offsets = np.linspace(-half, half, _PROFILE_STEPS)
    pts = along_raw[..., None, :] + offsets[:, None] * normal[..., None, :]  # 4 x n x S x 2
    flat = pts.reshape(-1, _PROFILE_STEPS, 2).astype(np.float32)
    profile = np.asarray(cv2.remap(gray, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REPLICATE), dtype=float)
    if gamma != 1.0:
        profile = 255.0 * np.power(profile / 255.0, gamma)
    edge = _step_positions(profile, offsets).reshape(4, n)
    good = np.isfinite(edge)
    if np.any(np.count_nonzero(good, axis=1) < max(3, n // 3)):
        return None
    edge_raw = along_raw + np.where(good, edge, 0.0)[..., None] * normal
    edge_ideal = _to_ideal(camera, edge_raw.reshape(-1, 2)).reshape(4, n, 2)
    lines = []
    for i in range(4):
        keep = good[i] & np.all(np.isfinite(edge_ideal[i]), axis=1)
        line = _fit_line(edge_ideal[i][keep])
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
    the row has no single clear step)."""
    n = profile.shape[1]
    third = max(n // 3, 1)
    dark = profile[:, :third].mean(axis=1)
    bright = profile[:, -third:].mean(axis=1)
    mid = 0.5 * (dark + bright)
    above = profile > mid[:, None]
    # A clean step crosses the mid level once; more crossings mean noise or a neighbour.
    crossings = np.count_nonzero(np.diff(above.astype(np.int8), axis=1), axis=1)
    j = np.argmax(above, axis=1)
    ok = (bright - dark >= 4.0) & (crossings == 1) & (j > 0) & above[:, -1]
    j = np.clip(j, 1, n - 1)
    rows = np.arange(profile.shape[0])
    v0, v1 = profile[rows, j - 1], profile[rows, j]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = (mid - v0) / (v1 - v0)
    # Linear interpolation of the mid-level crossing between the two samples.
    position = offsets[j - 1] + frac * (offsets[1] - offsets[0])
    return np.where(ok, position, np.nan)
