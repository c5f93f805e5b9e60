"""Detector settings: `DetectorConfig` and its choices (see `tags.detect`)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import cv2

from tags.errors import DetectionError

__all__ = ["CornerRefinement", "DetectorConfig", "RectifiedViews", "opencv_refinement"]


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


_REFINEMENT_CV: dict[CornerRefinement, int] = {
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
        large_window_min_perimeter_rate: the decimated (large-window) passes keep only
            quads whose perimeter is at least this fraction of the image's larger side:
            they are for large tags and uneven light, the small windows find the small
            tags, and each tiny quad costs OpenCV a bit read and berth a decode attempt.
        max_hamming: largest number of corrected bits to accept.
        decode_rejected: decode the quads OpenCV rejects with berth's own bit reader
            (recovers blurred tags).
        min_decision_margin: smallest decision margin (grey levels) to accept; the
            margin is the mean distance of the cells from the black/white threshold.
        min_side_px: smallest tag side (raw pixels) to report.
        full_frame_every_n: with a prediction, search the whole frame every N frames
            (7: a tag the prediction misses is found again within 0.47 s at 15 Hz).
        verify_every_n: a tracked tag's bits are re-read every N frames (its decode is
            skipped in between).
        track_refine_passes: edge-refinement passes for a tracked tag (its seed, the
            last corners moved by the prediction, is already close).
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
    large_window_min_perimeter_rate: float = 0.1
    max_hamming: int = 2
    decode_rejected: bool = True
    min_decision_margin: float = 20.0
    min_side_px: float = 8.0
    full_frame_every_n: int = 7
    verify_every_n: int = 5
    track_refine_passes: int = 1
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


def opencv_refinement(method: CornerRefinement) -> int:
    """Return OpenCV's `CORNER_REFINE_*` constant for a refinement choice."""
    return _REFINEMENT_CV[method]

