"""`berth groundtruth` with a marker in the sun glare or partly hidden (issue 15).

Every pose and seed here is a development one; 1080p at 2.8 mm/px (the benchmark's scale).
"""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from planning.world import WorldConfig, default_dataset_dir, load_world
from tags.errors import ConfigError
from tools.groundtruth import (
    BoatMarkers,
    DropReason,
    GroundtruthSettings,
    Occluder,
    References,
    load_markers,
    load_occluders,
    measure_frame,
    reference_geometry,
)
from tools.groundtruth.markers import BoatFix
from tools.sim.overhead import (
    DroneView,
    OverheadSettings,
    circle_position_map,
    dock_roof_m,
    drone_views,
    markers_visible,
    render_overhead,
)
from tools.sim.overhead_files import write_overhead_sidecars

HD = OverheadSettings(width_px=1920, height_px=1080, metres_per_px=0.0028, altitude_m=10.0)
POSE = np.array([1.2, -0.6, 0.7])


@pytest.fixture(scope="module")
def scene() -> tuple[WorldConfig, References, BoatMarkers, DroneView]:
    dataset = default_dataset_dir()
    world = load_world(dataset / "world.yaml")
    view = drone_views(np.array([0, 2_000_000_000]), world, HD, np.random.default_rng(8))[1]
    return (world, reference_geometry(world, circle_position_map(world)),
            load_markers(dataset / "boat.yaml"), view)


def _bow_px(view: DroneView, markers: BoatMarkers, along_body_m: float = 0.0) -> np.ndarray:
    """Return the bow stripe's centre (or a point along its length) in the frame, px."""
    c, s = math.cos(POSE[2]), math.sin(POSE[2])
    body = markers.bow.position_base_m + np.array([0.0, along_body_m])
    p = np.array([[c, -s], [s, c]]) @ body + POSE[:2]
    q = view.homography(HD) @ np.array([p[0], p[1], 1.0])
    out: np.ndarray = q[:2] / q[2]
    return out


def _measure(scene: tuple[WorldConfig, References, BoatMarkers, DroneView],
             view: DroneView, paint: tuple[np.ndarray, float] | None = None
             ) -> BoatFix | DropReason | None:
    world, refs, markers, _ = scene
    frame = render_overhead(view, world, POSE, 0.48, 0.26, HD, np.random.default_rng(9))
    if paint is not None:  # hide part of a marker under the hull's white
        centre, radius = paint
        yy, xx = np.mgrid[0:HD.height_px, 0:HD.width_px]
        frame[np.hypot(xx - centre[0], yy - centre[1]) <= radius] = (235, 235, 230)
    return measure_frame(frame, refs, markers, GroundtruthSettings(), None)[1]


def _error_mm(boat: BoatFix) -> float:
    return 1000.0 * math.hypot(boat.x_m - POSE[0], boat.y_m - POSE[1])


@pytest.mark.parametrize("distance_sigma", [0.7, 0.8, 1.0, 1.2])
def test_a_stripe_in_the_glare_is_measured_against_its_own_plateau(
        scene: tuple[WorldConfig, References, BoatMarkers, DroneView],
        distance_sigma: float) -> None:
    _, _, markers, view = scene
    # The glare centred beyond one end of the stripe, along it: the chroma falls across
    # the stripe toward the glare (its green channel clips). Planted: unmixing against the
    # core's plateau only drops all four (marker_occluded / marker_confidence); the HSV
    # saturation floor back at 90/100 drops the two nearest (marker_occluded).
    sigma_px = 0.06 * HD.width_px
    bow, end = _bow_px(view, markers), _bow_px(view, markers, 0.1)
    glare = bow + distance_sigma * sigma_px * (end - bow) / np.linalg.norm(end - bow)
    boat = _measure(scene, dataclasses.replace(view, glare_u_px=float(glare[0]),
                                               glare_v_px=float(glare[1])))
    assert isinstance(boat, BoatFix), boat
    assert _error_mm(boat) < 2.5


def test_the_glare_core_on_a_marker_drops_the_frame(
        scene: tuple[WorldConfig, References, BoatMarkers, DroneView]) -> None:
    _, _, markers, view = scene
    bow = _bow_px(view, markers)
    boat = _measure(scene, dataclasses.replace(view, glare_u_px=float(bow[0]),
                                               glare_v_px=float(bow[1])))
    assert isinstance(boat, DropReason), boat


@pytest.mark.parametrize("hidden_share", [0.2, 0.3, 0.4])
def test_a_stripe_partly_hidden_is_dropped_as_occluded_not_measured(
        scene: tuple[WorldConfig, References, BoatMarkers, DroneView],
        hidden_share: float) -> None:
    _, _, markers, view = scene
    assert isinstance(clean := _measure(scene, view), BoatFix) and _error_mm(clean) < 1.5
    # One end of the stripe (0.208 m long) painted over, as the roof's edge or a glare
    # core would hide it. Planted: without the area check the frame is measured with
    # the centre of what is left, 11-22 mm off, confidence 0.97-0.99 (the footprint
    # halves check does not see it).
    length_m = markers.bow.size_m[1]
    end = _bow_px(view, markers, 0.5 * length_m)
    inward = _bow_px(view, markers, 0.0) - end
    px_per_m = float(np.linalg.norm(inward)) / (0.5 * length_m)
    radius_px = 40.0
    centre = end + inward / np.linalg.norm(inward) * (hidden_share * length_m * px_per_m
                                                      - radius_px)
    boat = _measure(scene, view, (centre, radius_px))
    assert boat == DropReason.MARKER_OCCLUDED


def _roofed_measure(x_m: float, occluders: bool) -> tuple[BoatFix | DropReason | None, bool]:
    """Measure a boat entering the roofed berth bow first; also the renderer's truth."""
    dataset = default_dataset_dir()
    world = load_world(dataset / "world.yaml")
    roofed = dataclasses.replace(HD, dock_roof=True)
    roof = (Occluder(dock_roof_m(world)),) if occluders else ()
    refs = reference_geometry(world, circle_position_map(world), roof)
    view = drone_views(np.array([0, 3_000_000_000]), world, roofed,
                       np.random.default_rng(5))[1]
    pose = np.array([x_m, 0.01, math.pi - 0.05])
    frame = render_overhead(view, world, pose, 0.48, 0.26, roofed, np.random.default_rng(6))
    boat = measure_frame(frame, refs, load_markers(dataset / "boat.yaml"),
                         GroundtruthSettings(), None)[1]
    return boat, markers_visible(view, world, pose, 0.48, 0.26, roofed)


@pytest.mark.parametrize("x_m", [0.166, 0.17])
def test_a_marker_a_sliver_under_a_listed_roof_is_dropped_not_guessed(x_m: float) -> None:
    # The bow stripe's corner a few mm under the roof's edge (the renderer's truth: not
    # visible). Planted: without the roof listed as an occluder the frame is measured,
    # the stripe's centre pulled off by the hidden corner (area and fill checks pass).
    boat, visible = _roofed_measure(x_m, occluders=True)
    assert not visible
    assert boat == DropReason.MARKER_OCCLUDED


def test_a_boat_clear_of_a_listed_roof_is_measured() -> None:
    boat, visible = _roofed_measure(0.24, occluders=True)
    assert visible
    assert isinstance(boat, BoatFix), boat


def test_occluders_load_from_world_yaml_and_the_sim_lists_its_roof(tmp_path: Path) -> None:
    world_path = tmp_path / "world.yaml"
    shutil.copyfile(default_dataset_dir() / "world.yaml", world_path)
    assert load_occluders(world_path) == ()
    write_overhead_sidecars(tmp_path / "cam.yaml", None, dataclasses.replace(HD, dock_roof=True),
                            world_path)
    (roof,) = load_occluders(world_path)
    np.testing.assert_allclose(roof.polygon_m, dock_roof_m(load_world(world_path)))
    assert roof.height_m == 0.0
    world_path.write_text(world_path.read_text()
                          + "\noverhead_occluders:\n  - {polygon: [[0, 0], [1, 0]]}\n")
    with pytest.raises(ConfigError, match=r"overhead_occluders\[0\]\.polygon"):
        load_occluders(world_path)
