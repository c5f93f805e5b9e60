"""AprilTag detection: OpenCV's ArucoDetector, official corners, quality gates, ROI tracking.

`TagDetector.detect` turns one image into `TagObservation`s (both IPPE solutions per tag).
Where the speed comes from: two adaptive-threshold scales instead of OpenCV's three (the
large one on a 2x-decimated image), every tag of a frame refined, re-read and solved in one
batch, and, when a predicted camera pose is given, tracking: tags seen in the last frame
are re-measured from their moved corners by edge refinement alone (no quad search, no
decode; bits re-read every few frames), new or lost tags are searched only where the
layout says they should appear, and a full-frame pass every N frames picks up what the
prediction missed. Where the wide angle is handled: tags predicted far off-axis are searched in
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

import cv2
import numpy as np

from tags.camera import CameraModel
from tags.decode import decode_quads, read_tags_bits
from tags.detector_config import (
    CornerRefinement,
    DetectorConfig,
    RectifiedViews,
    opencv_refinement,
)
from tags.errors import DetectionError
from tags.family import (
    aruco_dictionary,
    family_size_cells,
    official_families,
    to_official_corners,
)
from tags.images import to_gray
from tags.layout import TagLayout
from tags.pose import observe_tags
from tags.rectify import PerspectiveView, make_perspective_view
from tags.refine import refine_corners_ideal
from tags.track import (
    Box,
    LayoutCorners,
    PredictedTag,
    Track,
    in_box,
    next_tracks,
    point_in_any_quad,
    point_in_quad,
    predict_tags,
    remeasure_tracks,
    search_boxes,
)
from tags.types import Corners, FloatArray, Image, Pose3, TagCornerDetection, TagObservation

__all__ = [
    "CornerRefinement",
    "DetectorConfig",
    "RectifiedViews",
    "TagDetector",
]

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
            perimeter = self.config.large_window_min_perimeter_rate if factor > 1 else 0.01
            self._detectors.append((self._make_detector(small, perimeter), factor))
        self._views: list[PerspectiveView] | None = None
        self._frame_index = 0
        self._layout_corners = None if layout is None else LayoutCorners.of(layout)
        self._tracks: dict[int, Track] = {}
        self._search_misses: dict[int, int] = {}
        self._verified: set[int] = set()
        # Ideal pixels of this frame's refined corners, for the tracks.
        self._ideal_of: dict[int, Corners] = {}
        # Tags whose edges could not be refined, kept in case no better view finds them.
        self._unrefined: dict[int, TagCornerDetection] = {}
        # Without a layout: where each id was seen this frame (one quad per place).
        self._places: dict[int, list[Corners]] = {}
        self._view_misses: dict[int, int] = {}
        self.stats: Counter[str] = Counter()

    def _make_detector(self, window_px: int, min_perimeter_rate: float
                       ) -> cv2.aruco.ArucoDetector:
        params = cv2.aruco.DetectorParameters()
        params.adaptiveThreshWinSizeMin = window_px
        params.adaptiveThreshWinSizeMax = window_px
        params.adaptiveThreshWinSizeStep = 10
        params.cornerRefinementMethod = opencv_refinement(self.config.corner_refinement)
        # Small tags need small perimeters; 8 px sides are the floor the bit reader handles.
        params.minMarkerPerimeterRate = min_perimeter_rate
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
            [det.decision_margin for det, _ in known], [det.hamming for det, _ in known],
            self._known_ideal([det.tag_id for det, _ in known]))
        observations = []
        for obs in solved:
            if obs is None or not np.all(np.isfinite(obs.corners_px)):
                self.stats["rejected_pose"] += 1
                continue
            observations.append(obs)
        self.stats["observations"] += len(observations)
        return observations

    def _known_ideal(self, tag_ids: list[int]) -> FloatArray | None:
        """This frame's ideal corners of the tags, if refinement gave them all."""
        if (not tag_ids or len(set(tag_ids)) < len(tag_ids)
                or any(i not in self._ideal_of for i in tag_ids)):
            return None
        return np.stack([self._ideal_of[i] for i in tag_ids])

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
        gray = to_gray(image)
        h, w = gray.shape[:2]
        if (w, h) != self.camera.size:
            raise DetectionError(f"image is {w}x{h}, the camera model {self.camera.size}")
        self.stats["frames"] += 1
        full = (T_map_cam_predicted is None or self.layout is None
                or self._frame_index % self.config.full_frame_every_n == 0)
        predicted = [] if T_map_cam_predicted is None or self._layout_corners is None else \
            predict_tags(self._layout_corners, self.camera, T_map_cam_predicted,
                         self._cos_max_view, self._cells)
        accepted: dict[int, TagCornerDetection] = {}
        self._verified = set()
        self._ideal_of = {}
        self._places = {}
        # Tracked tags are re-measured on every frame, full passes included (no
        # refine-and-decode from scratch); the searches then accept only the others.
        self._track(gray, predicted, accepted)
        tracked = set(accepted)
        if full:
            self.stats["full_frame_passes"] += 1
            self._accept(gray, self._run(gray, (0, 0, w, h), "raw"), accepted)
            if self.config.rectified_views is RectifiedViews.FIXED:
                for view in self.views:
                    self._accept(gray, self._run_view(gray, view, (0, 0, *view.size)),
                                 accepted)
            searched = set(accepted) - tracked
        else:
            # Search only for the predicted tags that no track re-measured, that fit in
            # the image at a reportable size, and that the last two searches did not
            # miss (the periodic full pass looks for those).
            rectify = (self.camera.fisheye
                       and self.config.rectified_views is not RectifiedViews.NONE)
            raw_boxes, view_boxes = search_boxes(
                [tag for tag in predicted if tag.tag_id not in tracked
                 and self._search_misses.get(tag.tag_id, 0) < 2 and self._findable(tag)],
                self.camera.size, self._views_for(predicted) if rectify else [], self.config)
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
            searched = set(accepted) - tracked
            for box, _ in raw_boxes:
                for tag in predicted:
                    if tag.tag_id not in accepted and in_box(tag.corners_px, box):
                        self._search_misses[tag.tag_id] = \
                            self._search_misses.get(tag.tag_id, 0) + 1
        for tag_id in accepted:
            self._search_misses.pop(tag_id, None)
        if full:
            self._search_misses = {}
        self._tracks = next_tracks(self._tracks, accepted, predicted, self._ideal_of,
                                   searched | self._verified, self._frame_index)
        self._frame_index += 1
        for tag_id, det in self._unrefined.items():
            if tag_id not in accepted:
                self.stats["accepted_unrefined"] += 1
                accepted[tag_id] = det
        self._unrefined = {}
        self.stats["detections"] += len(accepted)
        # By id, then (repeats of an id without a layout) left to right; with a layout
        # ids are unique and the id alone orders them.
        if self.layout is not None:
            return sorted(accepted.values(), key=lambda d: d.tag_id)
        return sorted(accepted.values(),
                      key=lambda d: (d.tag_id, float(d.corners_px[:, 0].mean())))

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
            if len(corners):
                official = to_official_corners(
                    np.asarray(corners, dtype=float).reshape(-1, 4, 2), self.config.family
                ) + offset
                found += [_Candidate(tag_id, pts, 0, float("nan"), source)
                          for pts, tag_id in zip(official, np.asarray(ids).ravel().tolist())]
            if (self.config.decode_rejected and self._official and len(rejected)
                    and (expected is None or len(found) < expected)):
                found += self._decode_rejected(
                    crop, np.asarray(rejected, dtype=float).reshape(-1, 4, 2), found, offset,
                    source)
        return found

    def _decode_rejected(self, crop: Image, quads_px: FloatArray, found: list[_Candidate],
                         offset: FloatArray, source: str) -> list[_Candidate]:
        """Decode, in one batch, the rejected quads that can be new tags: big enough to
        be reported, and not centred inside a tag already found (the same tag at another
        threshold scale, its inner data contours, or a quad decoded before it)."""
        sides = quads_px - quads_px[:, [3, 0, 1, 2]]
        big = np.hypot(sides[..., 0], sides[..., 1]).min(axis=1) >= self.config.min_side_px
        self.stats["rejected_quad_small"] += int(np.count_nonzero(~big))
        quads_px = quads_px[big]
        centres = quads_px.mean(axis=1) + offset
        found_quads = [c.corners_px for c in found]
        fresh = [i for i, centre in enumerate(centres)
                 if not point_in_any_quad(centre, found_quads)]
        self.stats["rejected_quad_inside_tag"] += len(centres) - len(fresh)
        decoded = decode_quads(crop, quads_px[fresh], self.config.family,
                               self.config.max_hamming)
        out: list[_Candidate] = []
        out_quads: list[Corners] = []
        for i, tag in zip(fresh, decoded):
            if tag is None or point_in_any_quad(centres[i], out_quads):
                continue
            self.stats["decoded_rejected"] += 1
            out_quads.append(tag.corners_px + offset)
            out.append(_Candidate(tag.tag_id, out_quads[-1], tag.hamming,
                                  tag.decision_margin, source))
        return out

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
        """Refine and check candidates, adding the first good one per tag to `accepted`.

        Candidates come best source first (OpenCV-decoded, then berth-decoded quads);
        a candidate whose edges cannot be refined gives way to the next candidate for its
        tag (or a rectified view) and is used, unrefined, only if none succeeds. Each
        round refines and re-reads the first open candidate of every tag in one batch.
        A tag is an id with a layout (ids are unique in a world); without one, each
        place an id is seen at (candidates whose quads overlap are one place).
        """
        pending = []
        if candidates:
            quads = np.stack([cand.corners_px for cand in candidates])
            edges = quads - quads[:, [3, 0, 1, 2]]
            big = np.hypot(edges[..., 0], edges[..., 1]).min(axis=1) >= self.config.min_side_px
            self.stats["rejected_small"] += int(np.count_nonzero(~big))
            pending = [(self._instance_key(cand), cand)
                       for cand, keep in zip(candidates, big.tolist()) if keep]
        while pending:
            batch: dict[int, _Candidate] = {}
            rest = []
            for key, cand in pending:
                if key in accepted:
                    self.stats["duplicates"] += 1
                elif key in batch:
                    rest.append((key, cand))
                else:
                    batch[key] = cand
            if not batch:
                break
            self._accept_batch(gray, batch, accepted)
            pending = rest

    def _instance_key(self, cand: _Candidate) -> int:
        """The `accepted` key of a candidate: its id, or with no layout its id plus
        `_INSTANCE_STRIDE` times the index of the place it is seen at."""
        if self.layout is not None:
            return cand.tag_id
        places = self._places.setdefault(cand.tag_id, [])
        centre = cand.corners_px.mean(axis=0)
        for index, quad in enumerate(places):
            if point_in_quad(centre, quad) or point_in_quad(quad.mean(axis=0), cand.corners_px):
                return cand.tag_id + _INSTANCE_STRIDE * index
        places.append(cand.corners_px)
        return cand.tag_id + _INSTANCE_STRIDE * (len(places) - 1)

    def _accept_batch(self, gray: Image, batch: dict[int, _Candidate],
                      accepted: dict[int, TagCornerDetection]) -> None:
        """Refine and check candidates of distinct tags (keyed as `accepted`), at once."""
        keys, cands = list(batch), list(batch.values())
        corners = np.stack([cand.corners_px for cand in cands])
        refined_ok = np.zeros(len(cands), dtype=bool)
        ideal = None
        if self.config.edge_refinement:
            corners, ideal, refined_ok = refine_corners_ideal(
                gray, corners, None, self.camera, self._cells, gamma=self.config.image_gamma)
            self.stats["edge_refinement_failed"] += int(np.count_nonzero(~refined_ok))
        if self._official:
            bits = read_tags_bits(gray, corners, self.config.family,
                                  [cand.tag_id for cand in cands])
        else:
            bits = [(0, float("nan"))] * len(cands)
        for index, (key, cand, ok, (hamming, margin)) in enumerate(
                zip(keys, cands, refined_ok, bits)):
            if self._official:
                if hamming > self.config.max_hamming:
                    self.stats["rejected_hamming"] += 1
                    continue
                if margin < self.config.min_decision_margin:
                    self.stats["rejected_margin"] += 1
                    continue
            det = TagCornerDetection(cand.tag_id, np.asarray(corners[index]),
                                     self.config.family, hamming, margin)
            if ok or not self.config.edge_refinement:
                accepted[key] = det
                if ideal is not None:
                    self._ideal_of[key] = ideal[index]
            else:
                self._unrefined.setdefault(key, det)

    # ------------------------------------------------------------------- ROI
    def _track(self, gray: Image, predicted: list[PredictedTag],
               accepted: dict[int, TagCornerDetection]) -> None:
        """Re-measure the tracked tags from their moved last corners (tags/track.py)."""
        pairs = [(tag, self._tracks[tag.tag_id]) for tag in predicted
                 if tag.tag_id in self._tracks]
        for tag_id, (det, ideal, verified) in remeasure_tracks(
                gray, pairs, self.camera, self._cells, self.config, self._frame_index,
                self.stats).items():
            accepted[tag_id] = det
            self._ideal_of[tag_id] = ideal
            if verified:
                self._verified.add(tag_id)

    def _views_for(self, predicted: list[PredictedTag]) -> list[PerspectiveView]:
        """The perspective views, built only once a tag is predicted far enough off-axis."""
        off_axis = self.config.off_axis_rectify_deg
        return self.views if any(t.off_axis_deg > off_axis for t in predicted) else []

    def _findable(self, tag: PredictedTag) -> bool:
        """Whether a predicted tag lies wholly in the image and is big enough to report."""
        return tag.in_image and tag.min_side_px >= self.config.min_side_px

# Ids are below 2**20 in every family: key = id + stride * place index stays unique.
_INSTANCE_STRIDE = 1 << 20
