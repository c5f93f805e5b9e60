"""What ground-truth extraction needs to know: references, markers, thresholds, drop reasons.

The boat's colour markers come from boat.yaml's optional `overhead_markers` section:

    overhead_markers:
      stern: {colour: pink, position: [-0.18, 0.0], radius: 0.03}   # base_link x, y, m
      bow: {colour: green, position: [0.15, 0.0], size: [0.036, 0.208]}  # along x, y
      height: 0.1   # the deck above the water, m (optional, default 0; per marker too)

Missing, they default to what `berth sim --overhead` paints (a pink dot at -0.375 L and
a green stripe centred at +0.3125 L on the centreline, L the boat's length). The yellow
reference circle comes from world.yaml's optional `overhead_circle: {centre: [x, y]}`,
else the simulator's placement on the dock. What hides the water from the drone (a roof
over the berth) is world.yaml's optional list

    overhead_occluders:
      - {polygon: [[-0.6, -0.3], [0.0, -0.3], [0.0, 0.3], [-0.6, 0.3]], height: 0.0}

of convex polygons in map (x, y, m) at a height above the water (m): a marker whose
footprint reaches one is not measured (`marker_occluded`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np

from tags.types import FloatArray
from tags.yamlio import Fields, load_yaml
from tools.groundtruth.plane import MappingModel

__all__ = ["COLOURS", "COLOUR_BGR", "READOUT_KEY", "BoatMarkers", "DropReason",
           "GroundtruthSettings", "MarkerSpec", "Occluder", "References",
           "load_circle_centre", "load_markers", "load_occluders", "load_readout_s"]

READOUT_KEY = "rolling_shutter_readout_s"
"""A camera YAML's optional key: the rolling shutter's readout time, s (absent: 0, global)."""


class DropReason(str, Enum):
    """Why a frame gave no measurement (the quality CSV's `dropped` column)."""

    NO_POOL = "no_pool"
    NO_CIRCLE = "no_circle"
    REFERENCE_EDGES = "reference_edges"
    REFERENCE_ERROR = "reference_error"
    STERN_MARKER = "stern_marker"
    BOW_MARKER = "bow_marker"
    MARKER_GEOMETRY = "marker_geometry"
    MARKER_CONFIDENCE = "marker_confidence"
    # Part of a marker missing (under the roof, washed out by glare): its unmixed area is
    # well short of the footprint's, and its centroid the centre of what is left.
    MARKER_OCCLUDED = "marker_occluded"
    SHUTTER_MOTION = "shutter_motion"  # rolling shutter: no measured neighbour frame


COLOURS: dict[str, tuple[tuple[int, int, int], tuple[int, int, int]]] = {
    "pink": ((150, 40, 50), (175, 255, 255)),
    "green": ((45, 40, 50), (80, 255, 255)),
    "yellow": ((20, 120, 50), (35, 255, 255)),
}
"""OpenCV HSV (H 0-180) ranges of the marker colours the renderer and the thesis used."""

COLOUR_BGR: dict[str, tuple[int, int, int]] = {
    "pink": (180, 60, 255), "green": (40, 220, 40), "yellow": (0, 230, 255)}
"""Nominal BGR of each colour (its chroma direction scores pixels for the centroids)."""


@dataclass(frozen=True)
class MarkerSpec:
    """One colour marker on the deck.

    Attributes:
        colour: a `COLOURS` name.
        position_base_m: its centre in base_link (x forward, y left), m.
        size_m: its extent along base_link x and y (a disc: its diameter twice), m.
        disc: a round dot (else a rectangle aligned with base_link).
        height_m: its height above the water plane, m (parallax under a tilted camera).
    """

    colour: str
    position_base_m: FloatArray
    size_m: tuple[float, float]
    disc: bool
    height_m: float = 0.0

    @property
    def area_m2(self) -> float:
        """Return its area, m^2."""
        sx, sy = self.size_m
        return float(np.pi * sx * sy / 4.0 if self.disc else sx * sy)


@dataclass(frozen=True)
class BoatMarkers:
    """The stern and bow markers; heading is the stern -> bow direction."""

    stern: MarkerSpec
    bow: MarkerSpec

    @property
    def separation_m(self) -> float:
        """Return the stern-to-bow marker distance, m."""
        return float(np.linalg.norm(self.bow.position_base_m - self.stern.position_base_m))


@dataclass(frozen=True)
class Occluder:
    """Something fixed between the drone and the water: a convex polygon (N, 2) in map, m,
    at `height_m` above the water."""

    polygon_m: FloatArray
    height_m: float = 0.0


@dataclass(frozen=True)
class References:
    """Fixed references in map: pool corners (4, 2), edges (start, end) and the circle, m.

    `occluders` are not references: the fixed things (a roof) that may hide the boat.
    """

    corners_m: FloatArray
    edges_m: tuple[tuple[FloatArray, FloatArray], ...]
    circle_m: FloatArray
    occluders: tuple[Occluder, ...] = ()


@dataclass(frozen=True)
class GroundtruthSettings:
    """Thresholds of the extraction (tuned on development seeds only).

    Attributes:
        water_hsv_lo, water_hsv_hi, yellow_hsv_lo, yellow_hsv_hi: HSV ranges.
        coarse_width_px: width the frame is reduced to for the coarse searches, px.
        circle_search_m: half size of the window searched for the circle, m.
        preview_width_px: width of the preview video, px.
        coarse_ransac_px: RANSAC threshold of the coarse similarity, px.
        edge_spacing_px: spacing of the edge samples, px.
        edge_search_px, edge_refine_px: half lengths of the edge profiles, px.
        edge_min_contrast: smallest red-channel step accepted as an edge, grey levels.
        edge_outlier_px: smallest residual at which a sample may be rejected, px.
        min_edge_samples: fewest inlier samples for a fit.
        circle_weight: weight of the circle's two rows against one edge sample's.
        max_reference_rms_px: frames whose edge RMS exceeds this are dropped, px.
        marker_window_px: half size of the sub-pixel centroid window beyond the blob, px.
        min_marker_confidence: frames whose weaker marker scores below are dropped.
        footprint_inset_px: a marker's footprint is shrunk by this before its fill is
            measured (its anti-aliased rim is not a wash-out), px.
        max_separation_error: largest relative error of the stern-bow distance.
        occluder_margin_px: a marker whose footprint at the measured pose comes this
            close to an occluder (world.yaml's `overhead_occluders`) is dropped, px.
        min_marker_area_ratio: frames where a marker's unmixed area is below this share
            of its footprint's image at the measured pose are dropped (`marker_occluded`).
        mapping: the water plane -> image model (a similarity is right for a nadir
            camera only; auto picks it per frame unless the homography fits better).
        similarity_tolerance_px: auto keeps the similarity while the homography explains
            less than this much more of the edges, sqrt((RSS_s - RSS_h) / n), px.
    """

    water_hsv_lo: tuple[int, int, int] = (85, 90, 50)
    water_hsv_hi: tuple[int, int, int] = (115, 255, 255)
    yellow_hsv_lo: tuple[int, int, int] = COLOURS["yellow"][0]
    yellow_hsv_hi: tuple[int, int, int] = COLOURS["yellow"][1]
    coarse_width_px: int = 480
    coarse_ransac_px: float = 12.0
    edge_spacing_px: float = 6.0
    edge_search_px: int = 12
    edge_refine_px: int = 5
    edge_min_contrast: float = 30.0
    edge_outlier_px: float = 0.6
    min_edge_samples: int = 40
    circle_weight: float = 3.0
    max_reference_rms_px: float = 0.8
    marker_window_px: int = 3
    min_marker_confidence: float = 0.95
    footprint_inset_px: float = 1.5
    max_separation_error: float = 0.06
    # Whole markers unmix to 0.93-1.03 of their footprint on development seeds; a marker
    # a third under the roof or washed out, 0.6-0.75 (and its centre 10+ px off).
    min_marker_area_ratio: float = 0.85
    occluder_margin_px: float = 1.0
    circle_search_m: float = 0.15
    preview_width_px: int = 960
    colours: dict[str, tuple[tuple[int, int, int], tuple[int, int, int]]] = field(
        default_factory=lambda: dict(COLOURS))
    mapping: MappingModel = MappingModel.AUTO
    similarity_tolerance_px: float = 0.3


def load_markers(path: str | Path) -> BoatMarkers:
    """Load the boat's overhead markers from boat.yaml (defaults: the renderer's).

    Raises:
        ConfigError: naming the file and field.
    """
    fields = Fields(load_yaml(path), path)
    length_m = fields.number("length", positive=True)
    beam_m = fields.number("beam", positive=True)
    half_l, half_b = 0.5 * length_m, 0.5 * beam_m
    # What tools.sim.overhead paints: a 3 cm dot at -0.75 L/2, a stripe 0.55..0.7 L/2 long
    # and 0.8 B/2 either side of the centreline.
    defaults = {
        "stern": ("pink", (-0.75 * half_l, 0.0), (0.06, 0.06), True),
        "bow": ("green", (0.625 * half_l, 0.0), (0.15 * half_l, 1.6 * half_b), False),
    }
    section = fields.sub("overhead_markers", {})
    # The deck's height above the water (both markers), unless a marker gives its own.
    deck_m = section.number("height", 0.0, lo=0.0) if section.has("height") else 0.0
    specs = {}
    for role, (colour, position, size, disc) in defaults.items():
        item = section.sub(role, {})
        name = item.string("colour", colour, choices=tuple(COLOURS))
        xy = item.vector("position", 2, list(position))
        if item.has("radius"):
            diameter = 2.0 * item.number("radius", positive=True)
            size, disc = (diameter, diameter), True
        elif item.has("size"):
            sx, sy = (float(v) for v in item.vector("size", 2))
            if min(sx, sy) <= 0:
                raise item.error("size", "both sides must be > 0")
            size, disc = (sx, sy), False
        height = item.number("height", lo=0.0) if item.has("height") else deck_m
        specs[role] = MarkerSpec(name, np.asarray(xy, dtype=float), size, disc, float(height))
    markers = BoatMarkers(stern=specs["stern"], bow=specs["bow"])
    if markers.separation_m < 0.05:
        raise section.error("bow", "the bow and stern markers must be >= 5 cm apart")
    return markers


def load_circle_centre(path: str | Path, default_m: FloatArray) -> FloatArray:
    """Return world.yaml's `overhead_circle.centre`, or `default_m`, (x, y) in map, m.

    Raises:
        ConfigError: naming the file and field.
    """
    fields = Fields(load_yaml(path), path)
    if not fields.has("overhead_circle"):
        return np.asarray(default_m, dtype=float)
    out: FloatArray = np.asarray(fields.sub("overhead_circle").vector("centre", 2), dtype=float)
    return out


def load_occluders(path: str | Path) -> tuple[Occluder, ...]:
    """Return world.yaml's `overhead_occluders` (none if absent).

    Raises:
        ConfigError: naming the file and field (a polygon needs >= 3 finite points).
    """
    data = load_yaml(path)
    fields = Fields(data, path)
    if not fields.has("overhead_occluders"):
        return ()
    items = data["overhead_occluders"] if isinstance(data, dict) else None
    if not isinstance(items, list):
        raise fields.error("overhead_occluders", "must be a list of {polygon, height}")
    out = []
    for i, item in enumerate(items):
        entry = Fields(item, path, f"overhead_occluders[{i}]")
        try:
            polygon = np.asarray(entry.raw("polygon"), dtype=float)
        except (TypeError, ValueError):
            polygon = None
        if (polygon is None or polygon.ndim != 2 or polygon.shape[1] != 2
                or len(polygon) < 3 or not np.all(np.isfinite(polygon))):
            raise entry.error("polygon", "must be >= 3 [x, y] points in metres")
        height = entry.number("height", lo=0.0) if entry.has("height") else 0.0
        out.append(Occluder(polygon, float(height)))
    return tuple(out)


def load_readout_s(path: str | Path) -> float:
    """Return a camera YAML's rolling-shutter readout (`rolling_shutter_readout_s`), s; 0 if absent.

    Raises:
        ConfigError: naming the file and field.
    """
    fields = Fields(load_yaml(path), path)
    if not fields.has(READOUT_KEY):
        return 0.0
    return fields.number(READOUT_KEY, lo=0.0, hi=1.0)
