"""Sub-pixel tag corners from the black square's edges, fitted where edges are straight.

Corner detectors (OpenCV's cornerSubPix) look at a window around each corner; on small
tags that window also holds the data cells' corners and the quiet zone's outer corner,
and the estimate drifts by a pixel or more. The square's *edges* carry far more
information: every pixel along them. So, as AprilTag does, sample the black-to-white step
across each edge at many points, locate it to sub-pixel precision, fit a line per edge and
intersect neighbours. The lines are fitted in undistorted (ideal pinhole) pixels, where a
fisheye's bent edges are straight again, and the corners are mapped back to raw pixels.

Every tag of a frame is refined in one batch: one lens round trip, one `cv2.remap` for all
edge profiles and closed-form line fits over arrays, so the cost is a few numpy calls per
frame rather than per tag (the per-tag Python loop was most of the detector's time).
"""

from __future__ import annotations

from functools import cache

import cv2
import numpy as np
import numpy.typing as npt

from tags.camera import CameraModel
from tags.types import Corners, FloatArray, Image

__all__ = ["refine_corners_batch", "refine_corners_ideal", "refine_corners_on_edges"]

BoolArray = npt.NDArray[np.bool_]

# Profile across an edge, in cells of the tag: inside the 1-cell black border and the
# 1-cell white quiet zone, clear of the data cells and the background.
_PROFILE_HALF_CELLS = 0.7
_PROFILE_STEPS = 15
# Edge points per edge: one per _POINT_SPACING_PX of side, within these bounds.
_POINT_SPACING_PX = 1.5
_POINTS_MIN, _POINTS_MAX = 6, 16
# Sample offsets across an edge, in profile half-widths.
_UNIT = np.linspace(-1.0, 1.0, _PROFILE_STEPS)
# Corner (and edge) i + 1 and i - 1, round the square.
_NEXT = np.array([1, 2, 3, 0])
_PREV = np.array([3, 0, 1, 2])


# Largest edge bow (raw px) for which the edges are fitted as straight lines in raw
# pixels, skipping the lens round trips (most tags that are small or near the axis).
_MAX_SAGITTA_PX = 0.02


def _edges_bend(camera: CameraModel, corners: FloatArray, ideal: FloatArray) -> BoolArray:
    """Per tag of Nx4x2 raw corners (and their ideal pixels): True when the lens bows an
    edge by more than `_MAX_SAGITTA_PX`."""
    mid_ideal = 0.5 * (ideal + ideal[:, _NEXT])
    mid_raw = camera.ideal_to_raw(mid_ideal.reshape(-1, 2)).reshape(corners.shape)
    chord_mid = 0.5 * (corners + corners[:, _NEXT])
    with np.errstate(invalid="ignore"):
        sagitta = np.linalg.norm(mid_raw - chord_mid, axis=2)
    bow = np.where(np.isfinite(sagitta), sagitta, np.inf)
    return np.asarray(np.max(bow, axis=1) > _MAX_SAGITTA_PX)


def refine_corners_on_edges(
    image: Image, corners_px: Corners, camera: CameraModel, cells: int = 8,
    iterations: int = 2, converged_px: float = 0.2, gamma: float = 2.2,
) -> Corners | None:
    """Refine one tag's four corners from sub-pixel edge points (straight-line fits).

    Args:
        image: grey image, raw (distorted) pixels.
        corners_px: 4x2 initial corners, official order (TL, TR, BR, BL), raw pixels;
            good to about a third of a cell.
        camera: the lens, so that edges are fitted where they are straight.
        cells: black-square side in cells (8 for tag36h11).
        iterations: most refinement passes (each starts from the last one's corners).
        converged_px: stop once no corner moves more than this, px.
        gamma: the camera's tone curve (see `refine_corners_batch`).

    Returns:
        4x2 refined raw corners, or None if an edge could not be measured (the caller
        keeps its own estimate then).
    """
    refined, ok = refine_corners_batch(image, np.asarray(corners_px, dtype=float)[None],
                                       camera, cells, iterations, converged_px, gamma)
    return np.asarray(refined[0]) if ok[0] else None


def refine_corners_batch(
    image: Image, corners_px: FloatArray, camera: CameraModel, cells: int = 8,
    iterations: int = 2, converged_px: float = 0.2, gamma: float = 2.2,
) -> tuple[FloatArray, BoolArray]:
    """Refine many tags' corners at once from sub-pixel edge points.

    Args:
        image: grey image, raw (distorted) pixels.
        corners_px: Nx4x2 initial corners, official order, raw pixels; each good to
            about a third of a cell.
        camera: the lens, so that edges are fitted where they are straight.
        cells: black-square side in cells (8 for tag36h11).
        iterations: most refinement passes (each starts from the last one's corners).
        converged_px: a tag stops once none of its corners moves more than this, px.
        gamma: the camera's tone curve (encoded = linear^(1/gamma)); edges are located
            at the half-way level in linear light, since blur mixes light linearly (on
            gamma-encoded values the half-way crossing shifts into the black square).

    Returns:
        (Nx4x2 refined raw corners, N bools: refined). A tag with an edge that could not
        be measured in any pass is not refined (its input corners are returned).
    """
    raw, _, ok = refine_corners_ideal(image, corners_px, None, camera, cells, iterations,
                                      converged_px, gamma)
    return raw, ok


def refine_corners_ideal(
    image: Image, corners_px: FloatArray, corners_ideal: FloatArray | None,
    camera: CameraModel, cells: int = 8, iterations: int = 2, converged_px: float = 0.2,
    gamma: float = 2.2,
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """`refine_corners_batch`, also taking and returning ideal (undistorted) pixels.

    Args:
        image, corners_px, camera, cells, iterations, converged_px, gamma: as
            `refine_corners_batch`.
        corners_ideal: Nx4x2 ideal pixels of `corners_px` if known (a tracker carries
            them from frame to frame), which saves the lens inversion; None computes them.

    Returns:
        (Nx4x2 raw corners, Nx4x2 their ideal pixels, N bools: refined).
    """
    gray = np.asarray(image)
    corners = np.array(corners_px, dtype=float).reshape(-1, 4, 2)
    count = corners.shape[0]
    ok = np.ones(count, dtype=bool)
    if count == 0:
        return corners, corners.copy(), ok
    lut = _linear_lut(gamma)
    if corners_ideal is None:
        ideal = camera.undistort_corners(corners)
    else:
        ideal = np.array(corners_ideal, dtype=float).reshape(-1, 4, 2)
    # One batch, one space: if any tag's edges bend, all are fitted in ideal pixels (a
    # straight tag's fit differs there by under _MAX_SAGITTA_PX, and a second batch would
    # cost more than the lens round trips it saves). A fisheye bends every edge.
    bends = camera.fisheye or bool(np.any(_edges_bend(camera, corners, ideal)))
    lens = camera if bends else None
    work_ideal = ideal.copy() if bends else corners.copy()
    if iterations == 1:
        # One pass (a tracker's): no convergence bookkeeping. A failed tag keeps its
        # input corners; the pass already returns those in raw pixels.
        out, work_ideal, ok = _refine_pass(gray, corners, work_ideal, lens, cells, lut)
        if not bends:
            work_ideal = camera.undistort_corners(out)
        work_ideal[~ok] = ideal[~ok]
        return out, work_ideal, ok
    active = np.ones(count, dtype=bool)
    out = corners.copy()
    for _ in range(iterations):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        # Each pass hands on its corners in both spaces: no lens round trip to restart.
        refined, refined_ideal, good = _refine_pass(gray, out[idx], work_ideal[idx], lens,
                                                    cells, lut)
        moved_px = np.sqrt(((refined - out[idx]) ** 2).sum(axis=2)).max(axis=1)
        ok[idx[~good]] = False
        active[idx[~good]] = False
        out[idx[good]] = refined[good]
        work_ideal[idx[good]] = refined_ideal[good]
        active[idx[good & (moved_px < converged_px)]] = False
    out[~ok] = corners[~ok]
    if not bends:  # the passes ran in raw pixels (pinhole lenses: a cheap inversion)
        work_ideal = camera.undistort_corners(out)
    work_ideal[~ok] = ideal[~ok]
    return out, work_ideal, ok


@cache
def _linear_lut(gamma: float) -> FloatArray | None:
    """Encoded grey level -> linear light (0..255) for a tone-curve gamma; None for 1."""
    if gamma == 1.0:
        return None
    return np.asarray(255.0 * (np.arange(256) / 255.0) ** gamma)


def _refine_pass(gray: Image, corners: FloatArray, ideal: FloatArray,
                 camera: CameraModel | None, cells: int, lut: FloatArray | None
                 ) -> tuple[FloatArray, FloatArray, BoolArray]:
    """One pass over Mx4x2 raw corners and their ideal pixels; `camera` None fits lines
    in raw pixels (edges straight enough, `ideal` = raw then). Returns (Mx4x2 raw
    corners, their ideal pixels, M bools: the pass succeeded).

    Written per coordinate (x and y arrays) with few numpy calls: the arrays are small,
    so the cost is the number of calls, not their size.
    """
    count = corners.shape[0]
    ok = np.asarray(np.isfinite(ideal).all(axis=(1, 2)))
    ideal = np.where(ok[:, None, None], ideal, 0.0)
    edge_raw = corners[:, _NEXT] - corners
    # Sums over the 4 corners / 4: what .mean(axis=1) computes, in one call fewer.
    side_raw = np.hypot(edge_raw[..., 0], edge_raw[..., 1]).sum(axis=1) / 4
    cell_raw = side_raw / cells
    n_points = np.clip(side_raw / _POINT_SPACING_PX, _POINTS_MIN, _POINTS_MAX).astype(int)
    n_max = int(n_points.max())
    # Stay a cell away from the corners: the perpendicular there meets the other edge.
    # Tags with fewer points than the largest repeat their last one (masked out below).
    j = np.arange(n_max)
    frac = np.minimum(j[None, :] / (n_points[:, None] - 1), 1.0)
    in_use = j[None, :] < n_points[:, None]  # M x n
    t = (1.0 / cells + frac * (1.0 - 2.0 / cells))[:, None, :, None]
    edge_dir = ideal[:, _NEXT] - ideal  # M x 4 x 2, edge i runs from corner i to i + 1
    along_ideal = ideal[:, :, None, :] + t * edge_dir[:, :, None, :]  # M x 4 x n x 2
    centres = ideal.sum(axis=1) / 4
    points = along_ideal.reshape(-1, 2)
    n_pts = points.shape[0]
    shape = (count, 4, n_max)
    if camera is None:
        along_raw = along_ideal
        cx, cy = centres[:, 0, None, None], centres[:, 1, None, None]
        tx = np.broadcast_to(edge_dir[:, :, None, 0], shape)
        ty = np.broadcast_to(edge_dir[:, :, None, 1], shape)
    else:
        # The lens Jacobian at each edge point carries the edge direction (straight in
        # ideal pixels) to raw pixels, and the measured offsets back: offsets are
        # sub-pixel to a few px, so the linearisation's error is far below the fit's noise.
        mapped, jac_all = camera.ideal_to_raw_jacobian(np.vstack([points, centres]))
        finite = np.asarray(np.isfinite(mapped).all(axis=1))
        ok &= finite[:n_pts].reshape(count, -1).all(axis=1) & finite[n_pts:]
        mapped = np.where(finite[:, None], mapped, 0.0)
        along_raw = mapped[:n_pts].reshape(count, 4, n_max, 2)
        cx, cy = mapped[n_pts:, 0, None, None], mapped[n_pts:, 1, None, None]
        j00, j01, j10, j11 = (jac_all[:n_pts, r, c].reshape(shape)
                              for r, c in ((0, 0), (0, 1), (1, 0), (1, 1)))
        dx, dy = edge_dir[:, :, None, 0], edge_dir[:, :, None, 1]
        tx, ty = j00 * dx + j01 * dy, j10 * dx + j11 * dy
    ax, ay = along_raw[..., 0], along_raw[..., 1]
    # Unit normal, oriented outward (black border inside, white quiet zone outside).
    length = np.maximum(np.hypot(tx, ty), 1e-12)
    flip = np.where(ty * (ax - cx) - tx * (ay - cy) < 0.0, -1.0, 1.0) / length
    nx, ny = ty * flip, -tx * flip
    half = np.maximum(_PROFILE_HALF_CELLS * cell_raw, 1.0)  # M
    # Sample points along each normal, M x 4 x n x S, straight into float32 remap maps.
    offsets = (half[:, None] * _UNIT[None, :])[:, None, None, :]
    map_x = (ax[..., None] + offsets * nx[..., None]).astype(np.float32)
    map_y = (ay[..., None] + offsets * ny[..., None]).astype(np.float32)
    # One long row: remap's narrow-map path (a row per profile) is several times slower.
    sampled = cv2.remap(gray, map_x.reshape(1, -1), map_y.reshape(1, -1), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE).reshape(-1, _PROFILE_STEPS)
    profile = lut[sampled] if lut is not None else np.asarray(sampled, dtype=float)
    edge = _step_positions(profile, np.repeat(half, 4 * n_max)).reshape(shape)
    good = np.isfinite(edge) & in_use[:, None, :]
    need = np.maximum(3, n_points // 3)
    ok &= (good.sum(axis=2) >= need[:, None]).all(axis=1)
    edge = np.where(good, edge, 0.0)
    sx, sy = edge * nx, edge * ny  # measured offsets, raw px
    px, py = along_ideal[..., 0], along_ideal[..., 1]
    if camera is None:
        ex, ey = px + sx, py + sy
    else:
        # Solve J d_ideal = d_raw per point (2x2 inverse by the adjugate).
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_det = 1.0 / (j00 * j11 - j01 * j10)
            ex = px + (j11 * sx - j01 * sy) * inv_det
            ey = py + (j00 * sy - j10 * sx) * inv_det
        good &= np.isfinite(ex) & np.isfinite(ey)
    centre, direction = _fit_lines(ex, ey, good)
    # Corner i joins edge i-1 (into it) and edge i (out of it).
    new_ideal, meets = _intersect(centre[:, _PREV], direction[:, _PREV], centre, direction)
    ok &= meets.all(axis=1) & (good.sum(axis=2) >= 3).all(axis=1)
    new_ideal = np.where(ok[:, None, None], new_ideal, ideal)
    raw = new_ideal if camera is None else \
        camera.ideal_to_raw(new_ideal.reshape(-1, 2)).reshape(count, 4, 2)
    # A refinement that moves a corner by more than half a cell found something else.
    with np.errstate(invalid="ignore"):
        moved = raw - corners
        ok &= (np.hypot(moved[..., 0], moved[..., 1]).max(axis=1) <= 0.5 * cell_raw + 0.5)
    keep = ok[:, None, None]
    return np.where(keep, raw, corners), np.where(keep, new_ideal, ideal), ok


def _fit_lines(x: FloatArray, y: FloatArray, weight: BoolArray
               ) -> tuple[FloatArray, FloatArray]:
    """Total-least-squares lines through the weighted points (x, y) of each (tag, edge).

    The direction is the principal axis of the 2x2 scatter [[a, b], [b, c]], at angle
    0.5 * atan2(2b, a - c).

    Returns:
        (centres M x 4 x 2, unit directions M x 4 x 2).
    """
    w = weight.astype(float)
    total = np.maximum(w.sum(axis=2), 1.0)
    x = np.where(weight, x, 0.0)
    y = np.where(weight, y, 0.0)
    mx = x.sum(axis=2) / total
    my = y.sum(axis=2) / total
    dx = (x - mx[..., None]) * w
    dy = (y - my[..., None]) * w
    a = (dx * dx).sum(axis=2)
    b = (dx * dy).sum(axis=2)
    c = (dy * dy).sum(axis=2)
    angle = 0.5 * np.arctan2(2.0 * b, a - c)
    centre = np.empty((*mx.shape, 2))
    centre[..., 0], centre[..., 1] = mx, my
    direction = np.empty((*mx.shape, 2))
    direction[..., 0], direction[..., 1] = np.cos(angle), np.sin(angle)
    return centre, direction


def _intersect(pa: FloatArray, da: FloatArray, pb: FloatArray, db: FloatArray
               ) -> tuple[FloatArray, BoolArray]:
    """Intersect lines pa + s da and pb + u db elementwise; (points, non-parallel)."""
    # s = cross(pb - pa, db) / cross(da, db).
    cross = da[..., 0] * db[..., 1] - da[..., 1] * db[..., 0]
    meets = np.abs(cross) >= 1e-9
    diff = pb - pa
    s = (diff[..., 0] * db[..., 1] - diff[..., 1] * db[..., 0]) / np.where(meets, cross, 1.0)
    return pa + s[..., None] * da, meets


def _step_positions(profile: FloatArray, half: FloatArray) -> FloatArray:
    """Return the sub-pixel offset of the dark-to-bright step in each profile row (NaN if
    the row has no single clear step); row r samples `_PROFILE_STEPS` offsets evenly
    from -half[r] to +half[r]."""
    n = profile.shape[1]
    third = max(n // 3, 1)
    dark = profile[:, :third].sum(axis=1) * (1.0 / third)
    bright = profile[:, -third:].sum(axis=1) * (1.0 / third)
    mid = 0.5 * (dark + bright)
    above = profile > mid[:, None]
    # A clean step crosses the mid level once; more crossings mean noise or a neighbour.
    crossings = (above[:, 1:] != above[:, :-1]).sum(axis=1)
    j = np.maximum(above.argmax(axis=1), 1)
    ok = (bright - dark >= 4.0) & (crossings == 1) & above[:, 0].__invert__() & above[:, -1]
    rows = np.arange(profile.shape[0])
    v0, v1 = profile[rows, j - 1], profile[rows, j]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = (mid - v0) / (v1 - v0)
    # Linear interpolation of the mid-level crossing between the two samples.
    position = half * ((j - 1 + frac) * (2.0 / (n - 1)) - 1.0)
    return np.where(ok, position, np.nan)
