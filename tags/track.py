"""ROI tracking helpers: where a layout's tags should appear, tracks, search boxes.

A pose prediction places every tag of the layout in the image at once (one projection
for all corners). A tag found in the last frame is then re-measured from its last
corners moved by the change of its predicted corners: the prediction's bias (map or
calibration error) cancels and only its frame-to-frame error is left, well inside the
edge refinement's capture range. Tags that are new or lost get a search box.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import cv2
import numpy as np

from tags.camera import CameraModel
from tags.decode import read_tags_bits
from tags.detector_config import DetectorConfig
from tags.layout import TagLayout
from tags.rectify import PerspectiveView
from tags.refine import refine_corners_ideal
from tags.types import Corners, FloatArray, Image, Pose3, TagCornerDetection

__all__ = [
    "Box",
    "LayoutCorners",
    "PredictedTag",
    "Track",
    "box_around",
    "in_box",
    "merge_boxes",
    "next_tracks",
    "point_in_any_quad",
    "point_in_quad",
    "predict_tags",
    "remeasure_tracks",
    "search_boxes",
]

Box = tuple[int, int, int, int]
"""(x0, y0, x1, y1) pixel box, exclusive of x1/y1."""


@dataclass(frozen=True)
class LayoutCorners:
    """A layout's tag corners and normals stacked once, for batched projection.

    Attributes:
        tag_ids: T ids.
        corners_map: T x 4 x 3 corners in map, official order, m.
        normals_map: T x 3 tag z axes in map.
    """

    tag_ids: tuple[int, ...]
    corners_map: FloatArray
    normals_map: FloatArray

    @classmethod
    def of(cls, layout: TagLayout) -> LayoutCorners:
        """Stack a layout's corners and normals."""
        specs = list(layout)
        if not specs:
            return cls((), np.zeros((0, 4, 3)), np.zeros((0, 3)))
        return cls(tuple(s.tag_id for s in specs),
                   np.stack([s.corners_map() for s in specs]),
                   np.stack([np.asarray(s.T_map_tag.rotation().matrix())[:, 2] for s in specs]))


@dataclass(frozen=True)
class PredictedTag:
    """Where a layout tag should appear in this frame.

    Attributes:
        tag_id: the id.
        corners_px: 4x2 predicted raw corners, official order.
        ideal_px: 4x2 the same in ideal (undistorted, same K) pixels.
        grown_px: 4x2 corners of the square grown by the quiet zone, raw px.
        grown_cam: 4x3 the same in the camera frame, m.
        off_axis_deg: angle of the tag centre from the optical axis, deg.
        min_side_px: shortest side of `corners_px`, px.
        in_image: all four `corners_px` lie inside the image.
    """

    tag_id: int
    corners_px: Corners
    ideal_px: Corners
    grown_px: Corners
    grown_cam: FloatArray
    off_axis_deg: float
    min_side_px: float
    in_image: bool


@dataclass(frozen=True)
class Track:
    """A tag measured in an earlier frame.

    Attributes:
        corners_px: its measured raw corners then.
        corners_ideal: the same in ideal pixels.
        predicted_px: its predicted corners then (to move `corners_px` by the change).
        predicted_ideal: the same in ideal pixels.
        hamming: bit errors at its last verification.
        decision_margin: margin at its last verification.
        verified_frame: frame index of its last bit verification.
    """

    corners_px: Corners
    corners_ideal: Corners
    predicted_px: Corners
    predicted_ideal: Corners
    hamming: int
    decision_margin: float
    verified_frame: int


def predict_tags(
    layout: LayoutCorners, camera: CameraModel, T_map_cam: Pose3, cos_max_view: float,
    cells: int,
) -> list[PredictedTag]:
    """Project every layout tag that faces the camera closely enough into the image.

    Args:
        layout: the stacked layout.
        camera: the lens.
        T_map_cam: predicted camera pose in map.
        cos_max_view: tags whose normal is further than this (cosine) from the line of
            sight are left out (seen from behind or too edge-on to decode).
        cells: black-square side in cells (the quiet zone is one more cell around).

    Returns:
        The tags in front of the lens, in layout order.
    """
    if not layout.tag_ids:
        return []
    T_cam_map = T_map_cam.inverse()
    R = np.asarray(T_cam_map.rotation().matrix())
    t = np.asarray(T_cam_map.translation())
    corners_cam = layout.corners_map @ R.T + t  # T x 4 x 3
    centre_cam = corners_cam.sum(axis=1) / 4  # the mean of the 4 corners
    normal_cam = layout.normals_map @ R.T
    distance = np.maximum(np.linalg.norm(centre_cam, axis=1), 1e-12)
    cos_view = np.sum(normal_cam * -centre_cam, axis=1) / distance
    grown_cam = centre_cam[:, None, :] + (corners_cam - centre_cam[:, None, :]) * (
        (cells + 2) / cells)
    count = len(layout.tag_ids)
    px = camera.project(np.concatenate([corners_cam, grown_cam], axis=1).reshape(-1, 3))
    px = px.reshape(count, 8, 2)
    off_axis = np.degrees(np.arccos(np.clip(centre_cam[:, 2] / distance, -1.0, 1.0)))
    # Ideal pixels: the pinhole K of the lens, no distortion (NaN behind the camera).
    z = corners_cam[..., 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = np.where(z > 1e-9, corners_cam[..., :2] / z, np.nan)
    K = camera.K
    ideal = np.empty(xy.shape)
    ideal[..., 0] = K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2]
    ideal[..., 1] = K[1, 1] * xy[..., 1] + K[1, 2]
    # Decided for all tags at once: the per-tag loop only builds the records.
    keep = (cos_view > cos_max_view) & np.isfinite(px).all(axis=(1, 2))
    corners_px = px[:, :4]
    sides = corners_px - corners_px[:, [3, 0, 1, 2]]
    min_side = np.hypot(sides[..., 0], sides[..., 1]).min(axis=1)
    w, h = camera.size
    with np.errstate(invalid="ignore"):
        inside = (corners_px >= 0.0) & (corners_px <= (w - 1.0, h - 1.0))
    in_image = np.asarray(inside.all(axis=(1, 2)))
    return [PredictedTag(layout.tag_ids[i], corners_px[i], ideal[i], px[i, 4:], grown_cam[i],
                         float(off_axis[i]), float(min_side[i]), bool(in_image[i]))
            for i in np.flatnonzero(keep).tolist()]


def box_around(px: FloatArray, pad_px: float, size: tuple[int, int]) -> Box | None:
    """Return the padded bounding box of pixels, clipped to an image; None if < 8 px."""
    w, h = size
    x0, y0 = np.floor(px.min(axis=0) - pad_px).astype(int)
    x1, y1 = np.ceil(px.max(axis=0) + pad_px).astype(int) + 1
    box = (max(int(x0), 0), max(int(y0), 0), min(int(x1), w), min(int(y1), h))
    if box[2] - box[0] < 8 or box[3] - box[1] < 8:
        return None
    return box


_MERGE_AREA_RATIO = 1.5


def _area(box: Box) -> int:
    return max(box[2] - box[0], 0) * max(box[3] - box[1], 0)


def merge_boxes(boxes: list[tuple[Box, int]]) -> list[tuple[Box, int]]:
    """Merge overlapping or nearby boxes (summing their tag counts): no region is searched
    twice and few detector calls are made."""
    merged = list(boxes)
    changed = True
    while changed:
        changed = False
        out: list[tuple[Box, int]] = []
        while merged:
            a, count_a = merged.pop()
            for i, (b, count_b) in enumerate(merged):
                union = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
                overlap = a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]
                # Each detector call has a fixed cost: join near boxes when the union
                # adds little area (tags along one wall share a band of the image).
                cheap = _area(union) <= _MERGE_AREA_RATIO * (_area(a) + _area(b))
                if overlap or cheap:
                    merged[i] = (union, count_a + count_b)
                    changed = True
                    break
            else:
                out.append((a, count_a))
        merged = out
    return merged


def search_boxes(
    predicted: list[PredictedTag], size: tuple[int, int], views: list[PerspectiveView],
    config: DetectorConfig,
) -> tuple[list[tuple[Box, int]], list[tuple[PerspectiveView, Box, int]]]:
    """Return raw search boxes (with the number of tags predicted in each, merged) and
    perspective-view boxes (with the off-axis tag each is for).

    Args:
        predicted: the tags to search for.
        size: (width, height) of the raw image, px.
        views: perspective views to search off-axis tags in (empty: none).
        config: ROI padding and the off-axis angle that calls for a view.
    """
    raw_boxes: list[tuple[Box, int]] = []
    view_boxes: list[tuple[PerspectiveView, Box, int]] = []
    for tag in predicted:
        # The quiet zone is part of what the detector must see.
        px = tag.grown_px
        side_px = float(np.max(np.linalg.norm(px - np.roll(px, 1, axis=0), axis=1)))
        pad = max(config.roi_margin * side_px, config.roi_min_margin_px)
        box = box_around(px, pad, size)
        if box is None:
            continue
        raw_boxes.append((box, 1))
        if views and tag.off_axis_deg > config.off_axis_rectify_deg:
            found = _view_box(views, tag.grown_cam, pad)
            if found is not None:
                view_boxes.append((*found, tag.tag_id))
    return merge_boxes(raw_boxes), view_boxes


def _view_box(views: list[PerspectiveView], corners_cam: FloatArray, pad_px: float
              ) -> tuple[PerspectiveView, Box] | None:
    rays = corners_cam / np.linalg.norm(corners_cam, axis=1, keepdims=True)
    # The view looking closest toward the tag sees it least distorted.
    view = max(views, key=lambda v: float(rays.mean(axis=0) @ v.R_cam_view[:, 2]))
    px = view.rays_to_view(rays)
    if not np.all(np.isfinite(px)):
        return None
    box = box_around(px, pad_px, view.size)
    return None if box is None else (view, box)


def in_box(px: Corners, box: Box) -> bool:
    """Whether every corner lies inside the box."""
    return bool(np.all((px[:, 0] >= box[0]) & (px[:, 0] < box[2])
                       & (px[:, 1] >= box[1]) & (px[:, 1] < box[3])))


def next_tracks(old: dict[int, Track], accepted: dict[int, TagCornerDetection],
                predicted: list[PredictedTag], ideal_of: dict[int, Corners],
                verified: set[int], frame_index: int) -> dict[int, Track]:
    """Return a track for every accepted tag with a prediction (the others are dropped).

    Args:
        old: the tracks before this frame.
        accepted: this frame's accepted detections by id.
        predicted: this frame's predicted tags.
        ideal_of: refined ideal-pixel corners by id (unrefined detections are not tracked).
        verified: ids whose bits were read this frame (searched afresh or re-verified).
        frame_index: this frame's index.
    """
    tracks: dict[int, Track] = {}
    for tag in predicted:
        det = accepted.get(tag.tag_id)
        ideal = ideal_of.get(tag.tag_id)
        if det is None or ideal is None or not np.all(np.isfinite(tag.ideal_px)):
            continue
        previous = old.get(tag.tag_id)
        fresh = tag.tag_id in verified or previous is None
        tracks[tag.tag_id] = Track(
            det.corners_px, ideal, tag.corners_px, tag.ideal_px, det.hamming,
            det.decision_margin,
            frame_index if fresh or previous is None else previous.verified_frame)
    return tracks


def remeasure_tracks(gray: Image, pairs: list[tuple[PredictedTag, Track]],
                     camera: CameraModel, cells: int, config: DetectorConfig,
                     frame_index: int, stats: Counter[str]
                     ) -> dict[int, tuple[TagCornerDetection, Corners, bool]]:
    """Re-measure tracked tags from their last corners moved by the prediction, in one batch.

    The decode is skipped: a track's bits are re-read only every `verify_every_n` frames
    (its last hamming and margin carried meanwhile); a re-read that fails drops it.

    Args:
        gray: the frame, mono.
        pairs: (this frame's prediction, the tag's track) per tracked tag.
        camera: the lens.
        cells: the family's tag size in cells.
        config: detector settings (refine passes, gates, verification period).
        frame_index: this frame's index.
        stats: the detector's counters (tracked, track_verified, track_lost_*), updated.

    Returns:
        By tag id: the detection, its refined ideal-pixel corners, and whether its bits
        were verified this frame.
    """
    out: dict[int, tuple[TagCornerDetection, Corners, bool]] = {}
    if not pairs:
        return out
    # Seeds: last corners moved by the change of the prediction, all tags at once.
    now_px = np.stack([tag.corners_px for tag, _ in pairs])
    now_ideal = np.stack([tag.ideal_px for tag, _ in pairs])
    then = np.array([(t.corners_px, t.corners_ideal, t.predicted_px, t.predicted_ideal)
                     for _, t in pairs], dtype=float)
    usable = np.flatnonzero(np.isfinite(now_ideal).all(axis=(1, 2)))
    if usable.size == 0:
        return out
    tracks = [pairs[i][1] for i in usable]
    ids = [pairs[i][0].tag_id for i in usable]
    then = then[usable]
    corners, ideal, ok = refine_corners_ideal(
        gray, then[:, 0] + (now_px[usable] - then[:, 2]),
        then[:, 1] + (now_ideal[usable] - then[:, 3]), camera, cells,
        iterations=config.track_refine_passes, gamma=config.image_gamma)
    w, h = camera.size
    inside = np.all((corners >= 0) & (corners <= np.array([w - 1, h - 1])), axis=(1, 2))
    edges = corners - corners[:, [3, 0, 1, 2]]
    sides = np.hypot(edges[..., 0], edges[..., 1]).min(axis=1)
    ok &= inside & (sides >= config.min_side_px)
    verify = [i for i in np.flatnonzero(ok)
              if frame_index - tracks[i].verified_frame >= config.verify_every_n]
    bits = dict(zip(verify, read_tags_bits(gray, corners[verify], config.family,
                                           [ids[i] for i in verify])))
    for i in np.flatnonzero(ok):
        if i in bits:
            hamming, margin = bits[i]
            stats["track_verified"] += 1
            if hamming > config.max_hamming or margin < config.min_decision_margin:
                stats["track_lost_verify"] += 1
                continue
        else:
            hamming, margin = tracks[i].hamming, tracks[i].decision_margin
        stats["tracked"] += 1
        out[ids[i]] = (TagCornerDetection(ids[i], corners[i], config.family, hamming, margin),
                       ideal[i], i in bits)
    stats["track_lost_refine"] += int(np.count_nonzero(~ok))
    return out


def point_in_quad(point: FloatArray, quad: Corners) -> bool:
    """Whether a pixel lies in (or on) a quad (4x2, either winding)."""
    return bool(cv2.pointPolygonTest(np.asarray(quad, dtype=np.float32).reshape(-1, 1, 2),
                                     (float(point[0]), float(point[1])), False) >= 0)


def point_in_any_quad(point: FloatArray, quads: list[Corners]) -> bool:
    """Whether a pixel lies in (or on) any of the quads (bounding boxes tried first)."""
    x, y = float(point[0]), float(point[1])
    return any(q[:, 0].min() <= x <= q[:, 0].max() and q[:, 1].min() <= y <= q[:, 1].max()
               and point_in_quad(point, q) for q in quads)
