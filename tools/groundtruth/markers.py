"""Colour markers in an overhead frame: HSV blobs, then sub-pixel centroids by unmixing.

A blob is found by its HSV range on a reduced frame; its centre is then refined at full
resolution: each pixel of a window around the blob is unmixed between the local background
colour (the window's rim) and the marker's colour (the blob's core) — an anti-aliased or
blurred edge pixel is such a linear mix — and the centroid is weighted by the marker
fraction. That keeps the centre sub-pixel without the bias of a thresholded mask.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from tags.frames import wrap_angle
from tags.types import FloatArray, Image
from tools.groundtruth.config import (
    COLOUR_BGR,
    BoatMarkers,
    DropReason,
    GroundtruthSettings,
    MarkerSpec,
    Occluder,
)
from tools.groundtruth.plane import PlaneMap

__all__ = ["Blob", "BoatFix", "Centroid", "find_blobs", "measure_boat", "pose_from_markers",
           "refine_centroid"]


@dataclass(frozen=True)
class Blob:
    """A marker candidate: centre (full-resolution px), area (px^2) and bounding box."""

    centre_px: FloatArray
    area_px: float
    box_px: tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive), full resolution


@dataclass(frozen=True)
class Centroid:
    """A refined marker: centre (px), unmixed area (px^2), chroma contrast, weights.

    `weight` is the marker fraction of each pixel of the window whose top-left pixel is
    `origin_px` (x, y).
    """

    centre_px: FloatArray
    area_px: float
    contrast: float
    weight: np.ndarray
    origin_px: tuple[int, int]


@dataclass(frozen=True)
class BoatFix:
    """The boat in one frame.

    Attributes:
        x_m, y_m: base_link in map, m.
        heading_rad: base_link's yaw in map, rad.
        stern_px, bow_px: the markers' sub-pixel centres, image px (their rows time a
            rolling shutter's exposure).
        confidence: the weaker marker's confidence, 0..1.
        stern_m, bow_m: the markers' centres in map (x, y), m.
    """

    x_m: float
    y_m: float
    heading_rad: float
    stern_px: FloatArray
    bow_px: FloatArray
    confidence: float
    stern_m: FloatArray
    bow_m: FloatArray


def find_blobs(hsv_small: np.ndarray, scale: float, lo: tuple[int, int, int],
               hi: tuple[int, int, int], min_area_px: float, keep: int = 3) -> list[Blob]:
    """Return the largest blobs of an HSV range, in full-resolution pixels.

    Args:
        hsv_small: the reduced frame in HSV.
        scale: the reduction (full px = small px / scale).
        lo, hi: the HSV range.
        min_area_px: smallest blob area at full resolution, px^2.
        keep: how many candidates to return, largest first.
    """
    mask = cv2.inRange(hsv_small, lo, hi)
    count, _, stats, centres = cv2.connectedComponentsWithStats(mask, connectivity=8)
    blobs = []
    for i in range(1, count):
        area = float(stats[i, cv2.CC_STAT_AREA]) / scale**2
        if area < min_area_px:
            continue
        x, y, w, h = (int(v) for v in stats[i, :4])
        box = (math.floor(x / scale), math.floor(y / scale), math.ceil((x + w) / scale),
               math.ceil((y + h) / scale))
        blobs.append(Blob((np.asarray(centres[i], dtype=float) + 0.5) / scale - 0.5, area, box))
    blobs.sort(key=lambda b: -b.area_px)
    return blobs[:keep]


# Reach of the local plateau (px): beyond an anti-aliased or JPEG-smeared edge's ramp.
_PLATEAU_REACH_PX = 3
# A local plateau below this share of the core's contrast is not unmixed against.
_MIN_PLATEAU_SHARE = 0.25


def refine_centroid(frame_bgr: Image, blob: Blob, lo: tuple[int, int, int],
                    hi: tuple[int, int, int], margin_px: int,
                    colour_bgr: tuple[int, int, int], local_plateau: bool = False
                    ) -> Centroid | None:
    """Return a blob's sub-pixel centre (px), its unmixed area (px^2) and chroma contrast.

    Each pixel is scored by its chroma along the marker's, s = <p, u> with
    u = c - mean(c) (c the marker's nominal BGR): adding white light (glare) leaves s
    unchanged. The score is unmixed between the window's rim (background) and the
    marker's plateau, w = clip((s - s_bg) / (s_fg - s_bg), 0, 1), and the centre is the
    w-weighted mean pixel position over the region connected to the blob. With
    `local_plateau`, s_fg is lowered to the marker's own local level where that is
    lower (glare); only for markers several `_PLATEAU_REACH_PX` across, since on a
    smaller one the local level is the marker's own edge profile.
    """
    h, w = frame_bgr.shape[:2]
    pad = margin_px + 2
    x0, y0 = max(0, blob.box_px[0] - pad), max(0, blob.box_px[1] - pad)
    x1, y1 = min(w, blob.box_px[2] + pad), min(h, blob.box_px[3] + pad)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return None
    window = frame_bgr[y0:y1, x0:x1].astype(np.float32)
    axis = np.asarray(colour_bgr, dtype=np.float32)
    axis = axis - axis.mean()
    axis /= float(np.linalg.norm(axis))
    score = window @ axis
    hsv = cv2.cvtColor(frame_bgr[y0:y1, x0:x1], cv2.COLOR_BGR2HSV)
    in_range = cv2.inRange(hsv, lo, hi)
    core = cv2.erode(in_range, np.ones((3, 3), np.uint8)) > 0
    if not np.any(core):
        core = in_range > 0
        if not np.any(core):
            return None
    rim = np.ones(window.shape[:2], dtype=bool)
    rim[1:-1, 1:-1] = False
    s_bg = float(np.median(score[rim]))
    s_fg = float(np.percentile(score[core], 75))
    contrast = s_fg - s_bg
    if contrast < 5.0:
        return None
    # The plateau a pixel is unmixed against: the core's, or lower where the marker's own
    # chroma is (the sun glare clips its bright channel, so the chroma falls across the
    # marker toward the glare; against the core's plateau that part would weigh less and
    # pull the centre away from the glare). Local: the smoothed score's maximum within
    # `_PLATEAU_REACH_PX` (an edge pixel still sees the plateau beside it), taken
    # relative to the smoothed core's level, so that smoothing a narrow marker's core
    # lowers nothing by itself.
    size = 2 * _PLATEAU_REACH_PX + 1
    smooth = cv2.blur(score, (3, 3))
    smooth_fg = float(np.percentile(smooth[core], 75)) - s_bg
    if smooth_fg <= 0:
        return None
    local = cv2.dilate(smooth, np.ones((size, size), np.uint8)) - s_bg
    plateau = (contrast * np.minimum(local, smooth_fg) / smooth_fg if local_plateau
               else np.full_like(score, contrast))
    # Where the local plateau is near the background there is no marker to unmix against.
    usable = plateau >= max(5.0, _MIN_PLATEAU_SHARE * contrast)
    weight = np.where(usable, np.clip((score - s_bg) / np.maximum(plateau, 1e-6), 0.0, 1.0),
                      0.0)
    # Only the region around the blob: another marker or the hull's edge is not it.
    near = cv2.dilate(in_range, np.ones((2 * margin_px + 1,) * 2, np.uint8))
    weight = np.where(near > 0, weight, 0.0)
    total = float(weight.sum())
    if total <= 0:
        return None
    yy, xx = np.mgrid[y0:y1, x0:x1]
    centre = np.array([float((weight * xx).sum()) / total, float((weight * yy).sum()) / total])
    return Centroid(centre, total, contrast, weight, (x0, y0))


def measure_boat(frame_bgr: Image, hsv_small: np.ndarray, scale: float,
                 plane: PlaneMap, markers: BoatMarkers, settings: GroundtruthSettings,
                 to_ideal_px: Callable[[FloatArray], FloatArray] | None = None,
                 occluders: tuple[Occluder, ...] = ()) -> BoatFix | DropReason:
    """Find the stern and bow markers and return base_link in map, or why not.

    Args:
        frame_bgr: the full frame.
        hsv_small: the frame reduced by `scale`, in HSV.
        scale: the reduction.
        plane: this frame's plane <-> pixel mapping (each marker maps at its height).
        markers: the boat's marker layout.
        settings: thresholds.
        to_ideal_px: maps (N, 2) image pixels to undistorted pixels (None: no lens model).
        occluders: fixed things over the water (a roof); a marker whose footprint at the
            measured pose comes within `settings.occluder_margin_px` of one is not measured.
    """
    px_per_m = plane.px_per_m(plane.to_map(np.array([[0.5 * frame_bgr.shape[1],
                                                      0.5 * frame_bgr.shape[0]]]))[0])
    found: dict[str, list[Centroid]] = {}
    for role, spec, reason in (("stern", markers.stern, DropReason.STERN_MARKER),
                               ("bow", markers.bow, DropReason.BOW_MARKER)):
        lo, hi = settings.colours[spec.colour]
        expected_px = spec.area_m2 * px_per_m**2
        blobs = find_blobs(hsv_small, scale, lo, hi, 0.2 * expected_px)
        wide = min(spec.size_m) * px_per_m >= 3 * _PLATEAU_REACH_PX
        refined = [c for c in (refine_centroid(frame_bgr, blob, lo, hi,
                                               settings.marker_window_px,
                                               COLOUR_BGR[spec.colour], wide)
                               for blob in blobs)
                   if c is not None and _area_ratio(c.area_px, expected_px) > 0.5]
        if not refined:
            return reason
        found[role] = refined
    def ideal(points_px: FloatArray) -> FloatArray:
        if to_ideal_px is None:
            return np.asarray(points_px, dtype=float).reshape(-1, 2)
        return np.asarray(to_ideal_px(np.asarray(points_px, dtype=float).reshape(-1, 2)),
                          dtype=float)

    best: tuple[float, Centroid, Centroid, FloatArray] | None = None
    separation_px = markers.separation_m * px_per_m
    for stern in found["stern"]:
        for bow in found["bow"]:
            pair_px = ideal(np.vstack([stern.centre_px, bow.centre_px]))
            distance = float(np.linalg.norm(pair_px[1] - pair_px[0]))
            error = abs(distance - separation_px) / separation_px
            if best is None or error < best[0]:
                best = (error, stern, bow, pair_px)
    assert best is not None  # both lists are non-empty
    error, stern, bow, pair_px = best
    if error > settings.max_separation_error:
        return DropReason.MARKER_GEOMETRY
    stern_m = plane.to_map(pair_px[:1], markers.stern.height_m)[0]
    bow_m = plane.to_map(pair_px[1:], markers.bow.height_m)[0]
    fix = pose_from_markers(stern_m, bow_m, markers, stern.centre_px, bow.centre_px, 1.0)
    # A marker partly under a roof is the centre of its visible part, pulled away from the
    # roof by half the part hidden: its footprint placed there still reaches under it.
    margin_m = settings.occluder_margin_px / px_per_m
    for spec in (markers.stern, markers.bow):
        reach_px = footprint_corners_px(spec, fix, plane, margin_m).astype(np.float32)
        for occluder in occluders:
            over_px = plane.to_image(occluder.polygon_m, occluder.height_m).astype(np.float32)
            overlap, _ = cv2.intersectConvexConvex(reach_px, over_px)
            if overlap > 0.0:
                return DropReason.MARKER_OCCLUDED
    # The search above only wants blobs of about the right size; a marker partly hidden
    # passes it with its centre pulled into the visible part. Judged against its own
    # footprint at the measured pose (the scale varies across a tilted frame).
    for centroid, spec in ((stern, markers.stern), (bow, markers.bow)):
        if centroid.area_px < settings.min_marker_area_ratio * footprint_area_px(spec, fix, plane):
            return DropReason.MARKER_OCCLUDED
    # Confidence: how evenly each marker's known footprint, placed at the measured pose,
    # is filled with its colour. Glare or shadow washing out part of a marker drags its
    # centroid toward the rest; the footprint then shows the missing part.
    inset_m = settings.footprint_inset_px / px_per_m
    confidence = min(
        _footprint_fill(stern, markers.stern, fix, plane, inset_m, ideal),
        _footprint_fill(bow, markers.bow, fix, plane, inset_m, ideal),
        min(1.0, stern.contrast / 60.0), min(1.0, bow.contrast / 60.0))
    if confidence < settings.min_marker_confidence:
        return DropReason.MARKER_CONFIDENCE
    return dataclasses.replace(fix, confidence=confidence)


def footprint_corners_px(spec: MarkerSpec, fix: BoatFix, plane: PlaneMap,
                         grow_m: float = 0.0) -> FloatArray:
    """Return the corners (4, 2) of the marker's box grown by `grow_m` at the pose, ideal px.

    Projected at the marker's own height (a disc: its bounding square).
    """
    c, s = math.cos(fix.heading_rad), math.sin(fix.heading_rad)
    half = 0.5 * np.asarray(spec.size_m, dtype=float) + grow_m
    corners_body = spec.position_base_m + half * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
    corners_map = corners_body @ np.array([[c, s], [-s, c]]) + np.array([fix.x_m, fix.y_m])
    return plane.to_image(corners_map, spec.height_m)


def footprint_area_px(spec: MarkerSpec, fix: BoatFix, plane: PlaneMap) -> float:
    """Return the marker's image area at the measured pose, px^2 (ideal pixels).

    The footprint's box is projected at the marker's own height: under a tilted camera
    the scale varies across the frame, so the frame centre's scale would misjudge it.
    """
    corners_px = footprint_corners_px(spec, fix, plane)
    box_px = float(abs(cv2.contourArea(corners_px.astype(np.float32))))
    return box_px * (math.pi / 4.0 if spec.disc else 1.0)


def _area_ratio(area_px: float, expected_px: float) -> float:
    ratio = area_px / max(expected_px, 1e-9)
    return float(min(ratio, 1.0 / ratio)) if ratio > 0 else 0.0


def _footprint_fill(centroid: Centroid, spec: MarkerSpec, fix: BoatFix, plane: PlaneMap,
                    inset_m: float, ideal: Callable[[FloatArray], FloatArray]) -> float:
    """Return how evenly the marker fills its footprint (shrunk by `inset_m`), 0..1.

    1 - the largest relative difference between the footprint's halves, or fill / 0.6
    if the marker is mostly gone.
    """
    h, w = centroid.weight.shape
    x0, y0 = centroid.origin_px
    yy, xx = np.mgrid[y0:y0 + h, x0:x0 + w]
    pixels = ideal(np.column_stack([xx.ravel(), yy.ravel()]).astype(float))
    in_map = plane.to_map(pixels, spec.height_m)
    c, s = math.cos(fix.heading_rad), math.sin(fix.heading_rad)
    rel = in_map - np.array([fix.x_m, fix.y_m])
    # body = R(heading)^T (p - base_link) - marker centre
    body = np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]])
    body -= spec.position_base_m
    half_x, half_y = 0.5 * spec.size_m[0] - inset_m, 0.5 * spec.size_m[1] - inset_m
    if half_x <= 0 or half_y <= 0:
        return 1.0  # too small to judge at this resolution
    if spec.disc:
        inside = np.hypot(body[:, 0], body[:, 1]) <= half_x
    else:
        inside = (np.abs(body[:, 0]) <= half_x) & (np.abs(body[:, 1]) <= half_y)
    weight = centroid.weight.ravel()
    if np.count_nonzero(inside) < 4:
        return 0.0
    fill = float(np.mean(weight[inside]))
    # A washed-out part drags the centroid only if it is lopsided: compare the halves
    # either side of the centre along each axis (a uniform loss, e.g. blur, moves nothing).
    lopsided = 0.0
    for axis in (0, 1):
        ahead = inside & (body[:, axis] > 0)
        behind = inside & (body[:, axis] < 0)
        if not (np.any(ahead) and np.any(behind)):
            return 0.0
        a, b = float(np.mean(weight[ahead])), float(np.mean(weight[behind]))
        lopsided = max(lopsided, abs(a - b) / max(a + b, 1e-9))
    return min(1.0 - lopsided, fill / 0.6)


def pose_from_markers(stern_m: FloatArray, bow_m: FloatArray, markers: BoatMarkers,
                       stern_px: FloatArray, bow_px: FloatArray, confidence: float) -> BoatFix:
    """Return base_link from the markers' map positions.

    heading = angle(bow_m - stern_m) - angle(bow_b - stern_b); then
    p = mean(m_map) - R(heading) mean(m_base), both markers weighted alike.
    """
    axis_base = markers.bow.position_base_m - markers.stern.position_base_m
    axis_map = bow_m - stern_m
    heading = math.atan2(axis_map[1], axis_map[0]) - math.atan2(axis_base[1], axis_base[0])
    heading = float(wrap_angle(heading))
    c, s = math.cos(heading), math.sin(heading)
    mid_base = 0.5 * (markers.bow.position_base_m + markers.stern.position_base_m)
    mid_map = 0.5 * (bow_m + stern_m)
    x = float(mid_map[0] - (c * mid_base[0] - s * mid_base[1]))
    y = float(mid_map[1] - (s * mid_base[0] + c * mid_base[1]))
    return BoatFix(x, y, heading, stern_px, bow_px, confidence,
                   np.asarray(stern_m, dtype=float), np.asarray(bow_m, dtype=float))


def marker_spec_summary(spec: MarkerSpec) -> str:
    """Return a short description of a marker for logs and the preview."""
    x, y = spec.position_base_m
    return f"{spec.colour} at ({x:+.3f}, {y:+.3f}) m"
