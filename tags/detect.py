"""AprilTag detection: OpenCV's ArucoDetector, official corners, quality gates, ROI tracking.

`TagDetector.detect` turns one image into `TagObservation`s (both IPPE solutions per tag).
Where the speed comes from: one adaptive-threshold scale instead of OpenCV's three, and,
when a predicted camera pose is given, searching only the regions where the layout's tags
should appear, with a full-frame pass every N frames to pick up what the prediction
missed. Where the wide angle is handled: tags predicted far off-axis are searched in
precomputed perspective views (`tags.rectify`) and their corners mapped back to raw pixels.

Corners come out in the official AprilTag order whatever OpenCV does (`tags.family`), in
raw (distorted) pixels, OpenCV convention. Every candidate is re-read with berth's own
bit sampler, which yields the hamming distance and an AprilTag-style decision margin that
the gates use (OpenCV reports neither).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import cv2
import numpy as np

from tags.camera import CameraModel
from tags.decode import decode_quad, read_tags_bits
from tags.errors import DetectionError
from tags.family import (
    aruco_dictionary,
    family_size_cells,
    official_families,
    to_official_corners,
)
from tags.layout import TagLayout
from tags.pose import observe_tags
from tags.rectify import PerspectiveView, make_perspective_view
from tags.refine import refine_corners_batch
from tags.types import Corners, FloatArray, Image, Pose3, TagCornerDetection, TagObservation

__all__ = [
    "CornerRefinement",
    "DetectorConfig",
    "RectifiedViews",
    "TagDetector",
    "load_image_gray",
]

Box = tuple[int, int, int, int]
"""(x0, y0, x1, y1) pixel box, exclusive of x1/y1."""


class CornerRefinement(Enum):
    """How OpenCV refines corner locations."""

    NONE = "none"
    SUBPIX = "subpix"
    CONTOUR = "contour"


class RectifiedViews(Enum):
    """When to search perspective views of a wide-angle image."""

    NONE = "none"
    PREDICTED = "predicted"
    """Only around tags a pose prediction places far off-axis."""
    FIXED = "fixed"
    """Fixed left/right views on every full-frame pass, plus predicted ones."""


_REFINEMENT_CV = {
    CornerRefinement.NONE: cv2.aruco.CORNER_REFINE_NONE,
    CornerRefinement.SUBPIX: cv2.aruco.CORNER_REFINE_SUBPIX,
    CornerRefinement.CONTOUR: cv2.aruco.CORNER_REFINE_CONTOUR,
}


@dataclass(frozen=True)
class DetectorConfig:
    """Detector settings.

    Attributes:
        family: tag family (`tag36h11`, ... or an OpenCV `DICT_*` name).
        threshold_windows_px: adaptive-threshold window sizes, px (odd); one is fastest,
            more find tags under uneven light.
        corner_refinement: OpenCV's corner refinement (the starting point).
        edge_refinement: refine corners from sub-pixel edge fits in undistorted pixels
            (`tags.refine`); far more accurate than corner windows on small tags.
        image_gamma: the camera's tone-curve gamma (2.2 for sRGB-like sensors, 1.0 for
            linear images); edges are located in linear light.
        search_gamma: exponent applied (as a lookup table) to the image the quad search
            runs on; > 1 darkens mid-greys, which keeps blurred thin borders of small
            tags dark, at the cost of contrast in dark scenes; 1.0 searches the image as is.
        large_window_decimate: decimation of the image the large threshold windows
            search (1: none); their quads are refined on the full image.
        decimate_windows_above_px: windows larger than this are decimated, px.
        max_hamming: largest number of corrected bits to accept.
        decode_rejected: decode the quads OpenCV rejects with berth's own bit reader
            (recovers blurred tags).
        min_decision_margin: smallest decision margin (grey levels) to accept; the
            margin is the mean distance of the cells from the black/white threshold.
        min_side_px: smallest tag side (raw pixels) to report.
        full_frame_every_n: with a prediction, search the whole frame every N frames.
        roi_margin: ROI padding as a fraction of the predicted tag side.
        roi_min_margin_px: smallest ROI padding, px.
        roi_max_view_angle_deg: tags predicted more edge-on than this (angle between the
            tag normal and the line of sight) get no ROI: they cannot be decoded, deg.
        rectified_views: when to search perspective views (wide-angle lenses only).
        off_axis_rectify_deg: tags whose centre is predicted further off-axis than this
            are searched in a rectified view as well as on the raw frame, deg.
        side_view_yaw_deg: direction of the fixed left/right views, deg.
        side_view_fov_deg: (horizontal, vertical) field of the fixed views, deg.
    """

    family: str = "tag36h11"
    threshold_windows_px: tuple[int, ...] = (7, 23)
    corner_refinement: CornerRefinement = CornerRefinement.SUBPIX
    edge_refinement: bool = True
    image_gamma: float = 2.2
    search_gamma: float = 1.3
    large_window_decimate: int = 2
    decimate_windows_above_px: int = 15
    max_hamming: int = 2
    decode_rejected: bool = True
    min_decision_margin: float = 20.0
    min_side_px: float = 8.0
    full_frame_every_n: int = 15
    roi_margin: float = 0.6
    roi_min_margin_px: int = 16
    roi_max_view_angle_deg: float = 78.0
    rectified_views: RectifiedViews = RectifiedViews.PREDICTED
    off_axis_rectify_deg: float = 55.0
    side_view_yaw_deg: float = 60.0
    side_view_fov_deg: tuple[float, float] = (70.0, 90.0)

    def __post_init__(self) -> None:
        if not self.threshold_windows_px or any(
                w < 3 or w % 2 == 0 for w in self.threshold_windows_px):
            raise DetectionError(
                f"threshold_windows_px must be odd sizes >= 3, got {self.threshold_windows_px}")
        if self.full_frame_every_n < 1:
            raise DetectionError("full_frame_every_n must be >= 1")


def load_image_gray(path: str | Path) -> Image:
    """Read an image file as 8-bit grey.

    Raises:
        DetectionError: naming the file if it is missing or cannot be decoded.
    """
    data = np.fromfile(str(path), dtype=np.uint8) if Path(path).is_file() else None
    if data is None:
        raise DetectionError(f"{path}: no such image file")
    image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise DetectionError(f"{path}: cannot decode image")
    return np.asarray(image)


def _gray(image: Image) -> Image:
    if image.ndim == 3:
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    return np.ascontiguousarray(image)


@dataclass(frozen=True)
class _Candidate:
    tag_id: int
    corners_px: Corners
    hamming: int
    decision_margin: float
    source: str


class TagDetector:
    """Detect one family's tags in images of one camera, with optional ROI tracking.

    Holds the OpenCV detector, the precomputed perspective views, a frame counter (for
    the periodic full-frame pass) and cumulative `stats`.
    """

    def __init__(
        self, camera: CameraModel, layout: TagLayout | None = None,
        config: DetectorConfig | None = None, default_size_m: float | None = None,
    ) -> None:
        """Build the detector.

        Args:
            camera: the lens images come from (raw, distorted pixels).
            layout: known tags (ids, sizes, poses); tags not in it are counted and
                skipped. Needed for ROI tracking.
            config: settings (defaults: `DetectorConfig()`).
            default_size_m: tag size used when `layout` is None, m.

        Raises:
            DetectionError: for an unknown family, or a layout of another family.
        """
        self.camera = camera
        self.layout = layout
        self.config = config or DetectorConfig()
        self.default_size_m = default_size_m
        family = self.config.family
        if layout is not None and layout.family != family:
            raise DetectionError(f"layout family {layout.family!r} != detector {family!r}")
        self._dictionary = aruco_dictionary(family)
        self._official = family in official_families()
        self._cells = family_size_cells(family)
        self._cos_max_view = math.cos(math.radians(self.config.roi_max_view_angle_deg))
        gamma = self.config.search_gamma
        self._linear_lut = None if gamma == 1.0 else np.round(
            255.0 * (np.arange(256) / 255.0) ** gamma).astype(np.uint8)
        # Large threshold windows run on a decimated image (a window of w // f there):
        # they are for large tags and uneven light, which decimation keeps.
        self._detectors = []
        for window_px in self.config.threshold_windows_px:
            factor = self.config.large_window_decimate \
                if window_px > self.config.decimate_windows_above_px else 1
            small = max(3, (window_px // factor) | 1)
            self._detectors.append((self._make_detector(small), factor))
        self._views: list[PerspectiveView] | None = None
        self._frame_index = 0
        # Tags whose edges could not be refined, kept in case no better view finds them.
        self._unrefined: dict[int, TagCornerDetection] = {}
        self._view_misses: dict[int, int] = {}
        self.stats: Counter[str] = Counter()

    def _make_detector(self, window_px: int) -> cv2.aruco.ArucoDetector:
        params = cv2.aruco.DetectorParameters()
        params.adaptiveThreshWinSizeMin = window_px
        params.adaptiveThreshWinSizeMax = window_px
        params.adaptiveThreshWinSizeStep = 10
        params.cornerRefinementMethod = _REFINEMENT_CV[self.config.corner_refinement]
        # Small tags need small perimeters; 8 px sides are the floor the bit reader handles.
        params.minMarkerPerimeterRate = 0.01
        params.minDistanceToBorder = 1
        return cv2.aruco.ArucoDetector(self._dictionary, params)

    # ----------------------------------------------------------------- views
    @property
    def views(self) -> list[PerspectiveView]:
        """The fixed left/right perspective views (built on first use; empty for pinholes)."""
        if self._views is None:
            self._views = []
            if self.camera.fisheye and self.config.rectified_views is not RectifiedViews.NONE:
                yaw = math.radians(self.config.side_view_yaw_deg)
                hfov, vfov = (math.radians(a) for a in self.config.side_view_fov_deg)
                focal = float(self.camera.K[0, 0])
                self._views = [
                    make_perspective_view(self.camera, name, sign * yaw, 0.0, hfov, vfov, focal)
                    for name, sign in (("left", -1.0), ("right", 1.0))
                ]
        return self._views

    # ---------------------------------------------------------------- detect
    def detect(
        self, image: Image, stamp_ns: int, T_map_cam_predicted: Pose3 | None = None
    ) -> list[TagObservation]:
        """Detect tags in one frame and solve both IPPE poses for each.

        Args:
            image: raw frame (mono or BGR), the camera's resolution.
            stamp_ns: frame time, ns.
            T_map_cam_predicted: predicted camera pose in map; with a layout it switches
                on ROI tracking (full frame every `full_frame_every_n` frames).

        Returns:
            One observation per accepted tag of the layout (all tags if no layout),
            sorted by id.
        """
        found = [(det, self._size_of(det.tag_id))
                 for det in self.detect_corners(image, T_map_cam_predicted)]
        known = [(det, size_m) for det, size_m in found if size_m is not None]
        solved = observe_tags(
            stamp_ns, [det.tag_id for det, _ in known],
            np.array([det.corners_px for det, _ in known]).reshape(-1, 4, 2),
            [size_m for _, size_m in known], self.camera,
            [det.decision_margin for det, _ in known], [det.hamming for det, _ in known])
        observations = []
        for obs in solved:
            if obs is None or not np.all(np.isfinite(obs.corners_px)):
                self.stats["rejected_pose"] += 1
                continue
            observations.append(obs)
        self.stats["observations"] += len(observations)
        return observations

    def _size_of(self, tag_id: int) -> float | None:
        if self.layout is not None:
            spec = self.layout.get(tag_id)
            if spec is None:
                self.stats["unknown_id"] += 1
                return None
            return spec.size_m
        if self.default_size_m is None:
            self.stats["no_size"] += 1
            return None
        return self.default_size_m

    def detect_corners(
        self, image: Image, T_map_cam_predicted: Pose3 | None = None
    ) -> list[TagCornerDetection]:
        """Detect tags and return their ids and official-order corners (no pose).

        Args:
            image: raw frame (mono or BGR).
            T_map_cam_predicted: optional predicted camera pose (see `detect`).

        Returns:
            Accepted detections, sorted by id; unknown ids are kept here (the layout
            only filters in `detect`).

        Raises:
            DetectionError: if the image size differs from the camera's.
        """
        gray = _gray(image)
        h, w = gray.shape[:2]
        if (w, h) != self.camera.size:
            raise DetectionError(f"image is {w}x{h}, the camera model {self.camera.size}")
        self.stats["frames"] += 1
        full = (T_map_cam_predicted is None or self.layout is None
                or self._frame_index % self.config.full_frame_every_n == 0)
        self._frame_index += 1
        accepted: dict[int, TagCornerDetection] = {}
        if full:
            self.stats["full_frame_passes"] += 1
            self._accept(gray, self._run(gray, (0, 0, w, h), "raw"), accepted)
            if self.config.rectified_views is RectifiedViews.FIXED:
                for view in self.views:
                    self._accept(gray, self._run_view(gray, view, (0, 0, *view.size)),
                                 accepted)
        else:
            raw_boxes, view_boxes = self._predicted_boxes(T_map_cam_predicted)
            for box, expected in raw_boxes:
                self.stats["roi_passes"] += 1
                self._accept(gray, self._run(gray, box, "raw", expected), accepted)
            # Rectify only for the off-axis tags the raw frame did not give; a tag the
            # views keep missing (too small, too oblique) is retried only now and then.
            for view, box, tag_id in view_boxes:
                if tag_id in accepted:
                    continue
                misses = self._view_misses.get(tag_id, 0)
                if misses >= 2 and self._frame_index % self.config.full_frame_every_n:
                    continue
                self._accept(gray, self._run_view(gray, view, box), accepted)
                self._view_misses[tag_id] = 0 if tag_id in accepted else misses + 1
        for tag_id, det in self._unrefined.items():
            if tag_id not in accepted:
                self.stats["accepted_unrefined"] += 1
                accepted[tag_id] = det
        self._unrefined = {}
        self.stats["detections"] += len(accepted)
        return [accepted[k] for k in sorted(accepted)]

    def _run(self, gray: Image, box: Box, source: str, expected: int | None = None
             ) -> list[_Candidate]:
        """Detect in a box; decode OpenCV's rejected quads unless `expected` tags (the
        number predicted in the box) were all decoded already."""
        x0, y0, x1, y1 = box
        crop = gray if (x0, y0, x1, y1) == (0, 0, gray.shape[1], gray.shape[0]) else \
            np.ascontiguousarray(gray[y0:y1, x0:x1])
        found: list[_Candidate] = []
        offset = np.array([x0, y0], dtype=float)
        # Quads are searched in linear light: blur thins a small tag's dark border on a
        # gamma-encoded image until the thresholded border breaks; linear, it holds.
        search = cv2.LUT(crop, self._linear_lut) if self._linear_lut is not None else crop
        decimated: Image | None = None
        for detector, factor in self._detectors:
            if expected is not None and len(found) >= expected:
                break  # an ROI's predicted tags are all in: skip the other scales
            if factor == 1:
                corners, ids, rejected = detector.detectMarkers(search)
            else:
                if decimated is None:
                    decimated = cv2.resize(search, None, fx=1.0 / factor, fy=1.0 / factor,
                                           interpolation=cv2.INTER_AREA)
                corners, ids, rejected = detector.detectMarkers(decimated)
                # Decimated pixel i is the mean of full pixels f*i .. f*i + f-1.
                corners = [factor * np.asarray(c, dtype=float) + 0.5 * (factor - 1)
                           for c in corners]
                rejected = [factor * np.asarray(q, dtype=float) + 0.5 * (factor - 1)
                            for q in rejected]
            for tag_corners, tag_id in zip(corners, np.asarray(ids).ravel()):
                pts = to_official_corners(np.asarray(tag_corners, dtype=float).reshape(4, 2),
                                          self.config.family)
                found.append(_Candidate(int(tag_id), pts + offset, 0, float("nan"), source))
            if (self.config.decode_rejected and self._official
                    and (expected is None or len(found) < expected)):
                for quad in rejected:
                    quad_px = np.asarray(quad, dtype=float).reshape(4, 2)
                    if not self._worth_decoding(quad_px, found, offset):
                        continue
                    decoded = decode_quad(crop, quad_px, self.config.family,
                                          self.config.max_hamming)
                    if decoded is not None:
                        self.stats["decoded_rejected"] += 1
                        found.append(_Candidate(decoded.tag_id, decoded.corners_px + offset,
                                                decoded.hamming, decoded.decision_margin,
                                                source))
        return found

    def _worth_decoding(self, quad_px: Corners, found: list[_Candidate],
                        offset: FloatArray) -> bool:
        """Whether a rejected quad can be a new tag: big enough to be reported, and not
        centred inside a tag already found (the same tag at another threshold scale,
        or its inner data contours)."""
        side_px = float(np.min(np.linalg.norm(quad_px - np.roll(quad_px, 1, axis=0), axis=1)))
        if side_px < self.config.min_side_px:
            self.stats["rejected_quad_small"] += 1
            return False
        centre = quad_px.mean(axis=0) + offset
        for cand in found:
            c = cand.corners_px
            if (c[:, 0].min() <= centre[0] <= c[:, 0].max()
                    and c[:, 1].min() <= centre[1] <= c[:, 1].max()
                    and cv2.pointPolygonTest(c.astype(np.float32).reshape(-1, 1, 2),
                                             (float(centre[0]), float(centre[1])),
                                             False) >= 0):
                self.stats["rejected_quad_inside_tag"] += 1
                return False
        return True

    def _run_view(self, gray: Image, view: PerspectiveView, box: Box) -> list[_Candidate]:
        self.stats["rectified_passes"] += 1
        rendered = view.render(gray, box)
        found = []
        for cand in self._run(rendered, (0, 0, rendered.shape[1], rendered.shape[0]),
                              view.name):
            in_view = cand.corners_px + np.array([box[0], box[1]], dtype=float)
            raw = view.view_to_raw(self.camera, in_view)
            if np.all(np.isfinite(raw)):
                found.append(_Candidate(cand.tag_id, raw, 0, float("nan"), view.name))
        return found

    def _accept(self, gray: Image, candidates: list[_Candidate],
                accepted: dict[int, TagCornerDetection]) -> None:
        """Refine and check candidates, adding the first good one per id to `accepted`.

        Candidates come best source first (OpenCV-decoded, then berth-decoded quads);
        a candidate whose edges cannot be refined gives way to the next candidate for its
        id (or a rectified view) and is used, unrefined, only if none succeeds. Each
        round refines and re-reads the first open candidate of every id in one batch.
        """
        pending = []
        for cand in candidates:
            side_px = float(np.min(np.linalg.norm(
                cand.corners_px - np.roll(cand.corners_px, 1, axis=0), axis=1)))
            if side_px < self.config.min_side_px:
                self.stats["rejected_small"] += 1
            else:
                pending.append(cand)
        while pending:
            batch: dict[int, _Candidate] = {}
            rest = []
            for cand in pending:
                if cand.tag_id in accepted:
                    self.stats["duplicates"] += 1
                elif cand.tag_id in batch:
                    rest.append(cand)
                else:
                    batch[cand.tag_id] = cand
            if not batch:
                break
            self._accept_batch(gray, list(batch.values()), accepted)
            pending = rest

    def _accept_batch(self, gray: Image, batch: list[_Candidate],
                      accepted: dict[int, TagCornerDetection]) -> None:
        """Refine and check candidates of distinct ids, all at once."""
        corners = np.stack([cand.corners_px for cand in batch])
        refined_ok = np.zeros(len(batch), dtype=bool)
        if self.config.edge_refinement:
            corners, refined_ok = refine_corners_batch(
                gray, corners, self.camera, self._cells, gamma=self.config.image_gamma)
            self.stats["edge_refinement_failed"] += int(np.count_nonzero(~refined_ok))
        if self._official:
            bits = read_tags_bits(gray, corners, self.config.family,
                                  [cand.tag_id for cand in batch])
        else:
            bits = [(0, float("nan"))] * len(batch)
        for cand, tag_corners, ok, (hamming, margin) in zip(batch, corners, refined_ok, bits):
            if self._official:
                if hamming > self.config.max_hamming:
                    self.stats["rejected_hamming"] += 1
                    continue
                if margin < self.config.min_decision_margin:
                    self.stats["rejected_margin"] += 1
                    continue
            det = TagCornerDetection(cand.tag_id, np.asarray(tag_corners), self.config.family,
                                     hamming, margin)
            if ok or not self.config.edge_refinement:
                accepted[cand.tag_id] = det
            else:
                self._unrefined.setdefault(cand.tag_id, det)

    # ------------------------------------------------------------------- ROI
    def _predicted_boxes(
        self, T_map_cam: Pose3
    ) -> tuple[list[tuple[Box, int]], list[tuple[PerspectiveView, Box, int]]]:
        """Return raw ROIs (with the number of tags predicted in each) and view ROIs
        (with the off-axis tag each is for)."""
        if self.layout is None:  # the caller's `full` test rules this out
            return [], []
        w, h = self.camera.size
        T_cam_map = T_map_cam.inverse()
        R = np.asarray(T_cam_map.rotation().matrix())
        t = np.asarray(T_cam_map.translation())
        cells = family_size_cells(self.config.family)
        raw_boxes: list[tuple[Box, int]] = []
        view_boxes: list[tuple[PerspectiveView, Box, int]] = []
        rectify = self.camera.fisheye and self.config.rectified_views is not RectifiedViews.NONE
        for spec in self.layout:
            # The quiet zone is part of what the detector must see.
            corners_cam = spec.corners_map() @ R.T + t
            centre_cam = corners_cam.mean(axis=0)
            normal_cam = R @ np.asarray(spec.T_map_tag.rotation().matrix())[:, 2]
            cos_view = float(normal_cam @ -centre_cam) / float(np.linalg.norm(centre_cam))
            if cos_view <= self._cos_max_view:
                continue  # seen from behind, or too edge-on to decode: not worth a pass
            grown = centre_cam + (corners_cam - centre_cam) * ((cells + 2) / cells)
            px = self.camera.project(grown)
            if not np.all(np.isfinite(px)):
                continue
            side_px = float(np.max(np.linalg.norm(px - np.roll(px, 1, axis=0), axis=1)))
            pad = max(self.config.roi_margin * side_px, self.config.roi_min_margin_px)
            x0, y0 = np.floor(px.min(axis=0) - pad).astype(int)
            x1, y1 = np.ceil(px.max(axis=0) + pad).astype(int) + 1
            box = (max(int(x0), 0), max(int(y0), 0), min(int(x1), w), min(int(y1), h))
            if box[2] - box[0] < 8 or box[3] - box[1] < 8:
                continue
            raw_boxes.append((box, 1))
            off_axis = math.degrees(math.acos(
                float(np.clip(centre_cam[2] / np.linalg.norm(centre_cam), -1.0, 1.0))))
            if rectify and off_axis > self.config.off_axis_rectify_deg:
                vbox = self._view_box(grown, pad)
                if vbox is not None:
                    view_boxes.append((*vbox, spec.tag_id))
        return _merge_boxes(raw_boxes), view_boxes

    def _view_box(
        self, corners_cam: FloatArray, pad_px: float
    ) -> tuple[PerspectiveView, Box] | None:
        rays = corners_cam / np.linalg.norm(corners_cam, axis=1, keepdims=True)
        if not self.views:
            return None
        # The view looking closest toward the tag sees it least distorted.
        view = max(self.views, key=lambda v: float(rays.mean(axis=0) @ v.R_cam_view[:, 2]))
        px = view.rays_to_view(rays)
        if not np.all(np.isfinite(px)):
            return None
        vw, vh = view.size
        x0, y0 = np.floor(px.min(axis=0) - pad_px).astype(int)
        x1, y1 = np.ceil(px.max(axis=0) + pad_px).astype(int) + 1
        box = (max(int(x0), 0), max(int(y0), 0), min(int(x1), vw), min(int(y1), vh))
        if box[2] - box[0] < 8 or box[3] - box[1] < 8:
            return None
        return view, box


_MERGE_AREA_RATIO = 1.5


def _area(box: Box) -> int:
    return max(box[2] - box[0], 0) * max(box[3] - box[1], 0)


def _merge_boxes(boxes: list[tuple[Box, int]]) -> list[tuple[Box, int]]:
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


def corners_to_array(detections: list[TagCornerDetection]) -> FloatArray:
    """Stack detections' corners into an Nx4x2 array (handy for drawing)."""
    if not detections:
        return np.zeros((0, 4, 2))
    return np.stack([d.corners_px for d in detections])
