"""The map -> image mapping of one overhead frame, from the pool's fixed references.

The references are what never moves: the pool's four water edges, the dock's faces and
the yellow circle on the dock. A coarse fit (water blob's rectangle + circle, RANSAC
similarity at quarter resolution) seeds a fine fit: the predicted edges are sampled
across at full resolution, each profile's 50 % crossing found to sub-pixel (exact for an
anti-aliased step edge), and the pixel -> map homography (or, for a nadir camera only, a
similarity) fitted on the point-to-line distances (`tools.groundtruth.plane`), twice,
with outlier samples (the boat over an edge, glare) rejected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from planning.world import WorldConfig
from tags.types import FloatArray, Image
from tools.groundtruth.config import DropReason, GroundtruthSettings, Occluder, References
from tools.groundtruth.plane import (
    MappingModel,
    fit_homography,
    fit_similarity,
    line_residual_px,
    project,
)

__all__ = ["Lens", "ReferenceFit", "coarse_fit", "fine_fit", "reference_geometry"]


class Lens(Protocol):
    """A camera's distortion: image pixels <-> ideal (undistorted, same K) pixels."""

    def to_ideal(self, points_px: FloatArray) -> FloatArray: ...

    def to_image(self, points_px: FloatArray) -> FloatArray: ...


@dataclass(frozen=True)
class EdgeLine:
    """A straight reference edge in map: from `start_m` to `end_m` (2,), m."""

    start_m: FloatArray
    end_m: FloatArray


@dataclass(frozen=True)
class ReferenceFit:
    """The mapping of one frame.

    Attributes:
        H_px_map: 3x3 homography taking map (x, y, 1) on the water, m, to ideal px.
        rms_px: RMS point-to-line residual of the inlier samples, px.
        samples: edge samples used (inliers).
        circle_px: the yellow circle's measured centre, px (NaN if not seen).
    """

    H_px_map: FloatArray
    rms_px: float
    samples: int
    circle_px: FloatArray


def reference_geometry(world: WorldConfig, circle_centre_m: FloatArray,
                       occluders: tuple[Occluder, ...] = ()) -> References:
    """Return the fixed references of a world: pool corners, edges and the circle.

    `occluders` (world.yaml's `overhead_occluders`) are carried along for the markers.
    """
    pool, dock = world.pool, world.dock
    corners = np.array([[pool.x_min_m, pool.y_min_m], [pool.x_max_m, pool.y_min_m],
                        [pool.x_max_m, pool.y_max_m], [pool.x_min_m, pool.y_max_m]])
    edges: list[tuple[FloatArray, FloatArray]] = []
    # The wall behind the dock is only water-to-deck outside the dock's face.
    inset = 0.05
    face = dock.face_half_width_m + inset
    edges += [(np.array([pool.x_min_m, pool.y_min_m + inset]),
               np.array([pool.x_min_m, -face])),
              (np.array([pool.x_min_m, face]),
               np.array([pool.x_min_m, pool.y_max_m - inset]))]
    edges += [(np.array([pool.x_max_m, pool.y_min_m + inset]),
               np.array([pool.x_max_m, pool.y_max_m - inset])),
              (np.array([pool.x_min_m + inset, pool.y_min_m]),
               np.array([pool.x_max_m - inset, pool.y_min_m])),
              (np.array([pool.x_min_m + inset, pool.y_max_m]),
               np.array([pool.x_max_m - inset, pool.y_max_m]))]
    # The dock's two blocks either side of the berth: their pool faces and their sides.
    inner, outer = dock.half_width_m, dock.face_half_width_m
    d = 0.03
    for sign in (1.0, -1.0):
        edges.append((np.array([0.0, sign * (inner + d)]), np.array([0.0, sign * (outer - d)])))
        for y in (inner, outer):
            edges.append((np.array([max(pool.x_min_m, dock.back_x_m) + d, sign * y]),
                          np.array([-d, sign * y])))
    return References(corners_m=corners, edges_m=tuple(edges), circle_m=circle_centre_m,
                      occluders=occluders)


def _blob_centre(mask: np.ndarray) -> FloatArray | None:
    count, _, stats, centres = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if count < 2:
        return None
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[best, cv2.CC_STAT_AREA] < 3:
        return None
    out: FloatArray = np.asarray(centres[best], dtype=float)
    return out


def coarse_fit(small_bgr: Image, scale: float, refs: References,
               settings: GroundtruthSettings) -> FloatArray | DropReason:
    """Return a rough map -> full-resolution pixel homography, or why there is none.

    The homography through the pool's four seen corners if the circle confirms it (any
    camera attitude), else a similarity (corners of the water's bounding box and the
    circle, RANSAC, the box's turn chosen by the circle: a nadir view with a corner cut).

    Args:
        small_bgr: the frame reduced by `scale` (full px = small px / scale).
        scale: the reduction factor (< 1).
        refs: the fixed references.
        settings: colour thresholds.

    Returns:
        The 3x3 homography, or the drop reason.
    """
    hsv = cv2.cvtColor(small_bgr, cv2.COLOR_BGR2HSV)
    water = cv2.inRange(hsv, settings.water_hsv_lo, settings.water_hsv_hi)
    water = cv2.morphologyEx(water, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    contours, _ = cv2.findContours(water, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return DropReason.NO_POOL
    biggest = max(contours, key=cv2.contourArea)
    if cv2.contourArea(biggest) < 0.05 * water.size:
        return DropReason.NO_POOL
    box = cv2.boxPoints(cv2.minAreaRect(cv2.convexHull(biggest))).astype(float)
    yellow = cv2.inRange(hsv, settings.yellow_hsv_lo, settings.yellow_hsv_hi)
    circle = _blob_centre(yellow)
    if circle is None:
        return DropReason.NO_CIRCLE
    circle = (circle + 0.5) / scale - 0.5
    box = (box + 0.5) / scale - 0.5
    # A camera looking down sees the map mirrored (z up, image v down): fit a proper
    # similarity to the map mirrored in y, then mirror back. The box's winding is made the
    # mirrored map's, and of its four turns the one that puts the circle where it is seen
    # wins.
    mirror = np.diag([1.0, -1.0])
    corners = refs.corners_m @ mirror
    if _signed_area(box) * _signed_area(corners) < 0:
        box = box[::-1]
    map_pts = np.vstack([corners, refs.circle_m @ mirror]).astype(np.float32)
    best: tuple[float, FloatArray] | None = None
    for turn in range(4):
        image_pts = np.vstack([np.roll(box, -turn, axis=0), circle]).astype(np.float32)
        # RANSAC over corners and circle: a corner cut by glare or the frame is rejected.
        affine, inliers = cv2.estimateAffinePartial2D(
            map_pts, image_pts, method=cv2.RANSAC,
            ransacReprojThreshold=settings.coarse_ransac_px)
        if affine is None or inliers is None or not inliers[-1]:
            continue
        miss = np.linalg.norm(map_pts @ affine[:, :2].T + affine[:, 2] - image_pts, axis=1)
        score = float(np.sum(np.minimum(miss, 4.0 * settings.coarse_ransac_px)))
        if best is None or score < best[0]:
            best = (score, affine)
    if settings.mapping is not MappingModel.SIMILARITY:
        tilted = _corner_homography(biggest, scale, box, circle, refs, settings)
        if tilted is not None:
            return tilted
    if best is None:
        return DropReason.NO_POOL
    out: FloatArray = np.vstack([np.hstack([best[1][:, :2] @ mirror, best[1][:, 2:3]]),
                                 [0.0, 0.0, 1.0]]).astype(float)
    return out


def _corner_homography(contour: np.ndarray, scale: float, box: FloatArray, circle: FloatArray,
                       refs: References, settings: GroundtruthSettings) -> FloatArray | None:
    """Return the homography through the pool's four seen corners, or None.

    The corners are the water hull's points nearest the bounding box's corners; of the
    box's four turns the one whose homography (exact on the corners) puts the circle
    within the RANSAC threshold of where it is seen wins. None if none does (a corner
    cut by the frame or glare: the similarity's RANSAC copes with that).
    """
    hull = cv2.convexHull(contour).reshape(-1, 2).astype(float)
    hull = (hull + 0.5) / scale - 0.5
    nearest = hull[np.argmin(np.linalg.norm(hull[None] - box[:, None], axis=2), axis=1)]
    best: tuple[float, FloatArray] | None = None
    for turn in range(4):
        image_pts = np.roll(nearest, -turn, axis=0).astype(np.float32)
        H = cv2.getPerspectiveTransform(refs.corners_m.astype(np.float32), image_pts)
        if H is None or not np.all(np.isfinite(H)) or abs(float(H[2, 2])) < 1e-12:
            continue
        miss = float(np.linalg.norm(project(H, refs.circle_m) - circle))
        if miss < settings.coarse_ransac_px and (best is None or miss < best[0]):
            best = (miss, np.asarray(H, dtype=float) / float(H[2, 2]))
    return None if best is None else best[1]


def _signed_area(polygon: FloatArray) -> float:
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _edge_samples(refs: References, H_px_map: FloatArray, spacing_px: float
                  ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Return sample points in map (N, 2), their edge's map normal (N, 2), offset (N,)
    and direction (N, 2)."""
    points, normals, offsets, directions = [], [], [], []
    H = H_px_map / H_px_map[2, 2]
    scale_px_per_m = math.sqrt(abs(np.linalg.det(H[:2, :2])))
    for start, end in refs.edges_m:
        length_m = float(np.linalg.norm(end - start))
        count = max(2, int(length_m * scale_px_per_m / spacing_px))
        t = (np.arange(count) + 0.5) / count
        pts = start + t[:, None] * (end - start)
        direction = (end - start) / length_m
        normal = np.array([-direction[1], direction[0]])
        points.append(pts)
        normals.append(np.repeat(normal[None], count, axis=0))
        directions.append(np.repeat(direction[None], count, axis=0))
        offsets.append(np.full(count, float(normal @ start)))
    return (np.vstack(points), np.vstack(normals), np.concatenate(offsets),
            np.vstack(directions))


def _crossings(channel: np.ndarray, centres_px: FloatArray, normals_px: FloatArray,
               half_px: int, min_contrast: float) -> FloatArray:
    """Return the signed distance (px) of the 50 % crossing along each normal; NaN if none.

    The profile is sampled bilinearly at 0.5 px steps from -half to +half; its two ends
    give the levels either side, and the crossing nearest the centre is interpolated.
    """
    steps = np.arange(-half_px, half_px + 0.25, 0.5, dtype=np.float32)
    xs = (centres_px[:, 0:1] + steps[None] * normals_px[:, 0:1]).astype(np.float32)
    ys = (centres_px[:, 1:2] + steps[None] * normals_px[:, 1:2]).astype(np.float32)
    profile = cv2.remap(channel, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    lo = np.median(profile[:, :4], axis=1)
    hi = np.median(profile[:, -4:], axis=1)
    contrast = hi - lo
    with np.errstate(divide="ignore", invalid="ignore"):
        q = (profile - lo[:, None]) / contrast[:, None] - 0.5
    above = q >= 0
    change = above[:, 1:] != above[:, :-1]
    change &= (np.abs(contrast) >= min_contrast)[:, None]
    centre = len(steps) // 2
    # The crossing nearest the centre of each profile (another edge may be in reach).
    distance = np.where(change, np.abs(np.arange(len(steps) - 1) + 0.5 - centre), np.inf)
    k = np.argmin(distance, axis=1)
    rows = np.arange(len(profile))
    q0, q1 = q[rows, k], q[rows, k + 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(q0 != q1, q0 / (q0 - q1), 0.5)
    out: FloatArray = np.where(np.isfinite(distance[rows, k]), steps[k] + 0.5 * frac, np.nan)
    return out


def fine_fit(frame_bgr: Image, H_px_map: FloatArray, refs: References,
             settings: GroundtruthSettings, circle_px: FloatArray | None = None,
             lens: Lens | None = None, tracked: bool = False) -> ReferenceFit | DropReason:
    """Refine a predicted mapping on the full-resolution edges (and the circle).

    Args:
        frame_bgr: the full frame.
        H_px_map: the predicted map -> ideal pixel homography.
        refs: the fixed references.
        settings: sampling and rejection thresholds, and the mapping model.
        circle_px: the measured circle centre (ideal px), when known.
        lens: the camera's distortion (None: ideal pixels are image pixels); the mapping
            is then to ideal pixels, and the edges are sampled where the lens puts them.
        tracked: the prediction is the previous frame's fit (close: the short profiles
            only), not a coarse fit.

    Returns:
        The fit, or why the frame has none.
    """
    channel = np.ascontiguousarray(frame_bgr[:, :, 2]).astype(np.float32)
    h, w = channel.shape
    points_m, normals_m, offsets_m, directions_m = _edge_samples(refs, H_px_map,
                                                                 settings.edge_spacing_px)
    H = H_px_map
    mirrored = bool(np.linalg.det(H_px_map[:2, :2]) * H_px_map[2, 2] < 0)
    rms = math.inf
    used = 0
    reaches = ((settings.edge_refine_px,) if tracked else
               (settings.edge_search_px, settings.edge_refine_px))
    for half_px in reaches:
        centres = project(H, points_m)
        # The edge's image direction at each sample (a homography bends no line).
        tangents = project(H, points_m + 0.01 * directions_m) - centres
        if lens is not None:
            tangents = lens.to_image(centres + tangents)
            centres = lens.to_image(centres)
            tangents -= centres
        normals_px = np.column_stack([-tangents[:, 1], tangents[:, 0]])
        normals_px /= np.linalg.norm(normals_px, axis=1, keepdims=True)
        inside = ((centres[:, 0] > half_px) & (centres[:, 0] < w - 1 - half_px)
                  & (centres[:, 1] > half_px) & (centres[:, 1] < h - 1 - half_px))
        shift = np.full(len(centres), np.nan)
        shift[inside] = _crossings(channel, centres[inside], normals_px[inside], half_px,
                                   settings.edge_min_contrast)
        ok = np.isfinite(shift)
        if np.count_nonzero(ok) < settings.min_edge_samples:
            return DropReason.REFERENCE_EDGES
        measured = centres[ok] + shift[ok, None] * normals_px[ok]
        if lens is not None:
            measured = lens.to_ideal(measured)
        keep = np.ones(len(measured), dtype=bool)
        model = (MappingModel.SIMILARITY if settings.mapping is MappingModel.SIMILARITY
                 else MappingModel.HOMOGRAPHY)
        for _ in range(3):
            G = _solve(measured[keep], normals_m[ok][keep], offsets_m[ok][keep], circle_px,
                       refs, settings, model, mirrored, refine=False)
            all_residual = line_residual_px(G, measured, normals_m[ok], offsets_m[ok])
            spread = max(settings.edge_outlier_px,
                         3.0 * 1.4826 * float(np.median(np.abs(all_residual[keep]))))
            new_keep = np.abs(all_residual) <= spread
            if np.count_nonzero(new_keep) < settings.min_edge_samples:
                return DropReason.REFERENCE_EDGES
            if np.array_equal(new_keep, keep):
                break
            keep = new_keep
        inliers = (measured[keep], normals_m[ok][keep], offsets_m[ok][keep])
        if settings.mapping is MappingModel.AUTO:
            similarity = _solve(*inliers, circle_px, refs, settings, MappingModel.SIMILARITY,
                                mirrored, refine=False)
            if _perspective_px(similarity, G, *inliers) < settings.similarity_tolerance_px:
                model, G = MappingModel.SIMILARITY, similarity
        if model is MappingModel.HOMOGRAPHY and half_px == reaches[-1]:
            G = _solve(*inliers, circle_px, refs, settings, model, mirrored, refine=True)
        H = np.asarray(np.linalg.inv(G), dtype=float)
        H = H / H[2, 2]
        final = line_residual_px(G, measured[keep], normals_m[ok][keep], offsets_m[ok][keep])
        rms = float(np.sqrt(np.mean(final**2)))
        used = int(np.count_nonzero(keep))
    if rms > settings.max_reference_rms_px:
        return DropReason.REFERENCE_ERROR
    circle = np.full(2, np.nan) if circle_px is None else circle_px
    return ReferenceFit(H_px_map=H, rms_px=rms, samples=used, circle_px=circle)


def _perspective_px(G_similarity: FloatArray, G_homography: FloatArray, points_px: FloatArray,
                    normals_m: FloatArray, offsets_m: FloatArray) -> float:
    """Return what the homography explains beyond the similarity: sqrt((RSS_s - RSS_h) / n), px."""
    rss_s = float(np.sum(line_residual_px(G_similarity, points_px, normals_m, offsets_m) ** 2))
    rss_h = float(np.sum(line_residual_px(G_homography, points_px, normals_m, offsets_m) ** 2))
    return math.sqrt(max(0.0, rss_s - rss_h) / max(1, len(points_px)))


def _solve(points_px: FloatArray, normals_m: FloatArray, offsets_m: FloatArray,
           circle_px: FloatArray | None, refs: References, settings: GroundtruthSettings,
           model: MappingModel, mirrored: bool, refine: bool) -> FloatArray:
    """Return the pixel -> map G of a mapping model (similarity or homography)."""
    if model is MappingModel.SIMILARITY:
        return fit_similarity(points_px, normals_m, offsets_m, circle_px, refs.circle_m,
                              settings.circle_weight, mirrored)
    return fit_homography(points_px, normals_m, offsets_m, circle_px, refs.circle_m,
                          settings.circle_weight, refine)
