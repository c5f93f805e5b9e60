"""Path geometry: arc length, curvature, closest point, look-ahead and the CSV round trip."""

from __future__ import annotations

import math
from pathlib import Path as FilePath

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planning.errors import PlanningError
from planning.path import Path, circle_path, load_path_csv, save_path_csv, straight_path
from tags.frames import wrap_angle


def test_full_circle_has_arc_length_two_pi_r_and_curvature_one_over_r() -> None:
    path = circle_path((0.5, -0.2), 0.8, spacing_m=0.002)
    assert path.length_m == pytest.approx(2 * math.pi * 0.8, rel=1e-5)
    np.testing.assert_allclose(path.curvature_1pm, 1 / 0.8, rtol=1e-3)
    clockwise = circle_path((0.0, 0.0), 0.5, sweep_rad=-math.pi)
    np.testing.assert_allclose(clockwise.curvature_1pm, -2.0, rtol=1e-3)


def test_straight_path_has_zero_curvature_and_constant_heading() -> None:
    path = straight_path((1.5, 0.5), (0.0, 0.0))
    assert path.length_m == pytest.approx(math.hypot(1.5, 0.5))
    np.testing.assert_allclose(path.curvature_1pm, 0.0, atol=1e-12)
    np.testing.assert_allclose(path.heading_rad, math.atan2(-0.5, -1.5))


def test_closest_point_on_a_circle_lies_on_the_ray_from_the_centre() -> None:
    path = circle_path((0.0, 0.0), 1.0, spacing_m=0.001)
    closest = path.closest_point(0.0, 1.5)
    assert (closest.x_m, closest.y_m) == pytest.approx((0.0, 1.0), abs=1e-4)
    assert closest.distance_m == pytest.approx(0.5, abs=1e-4)
    assert closest.s_m == pytest.approx(math.pi / 2, abs=1e-3)
    # Outside a CCW circle is to the right of the direction of travel.
    assert closest.signed_distance_m == pytest.approx(-0.5, abs=1e-4)
    assert abs(wrap_angle(closest.heading_rad - math.pi)) < 1e-3


def test_look_ahead_moves_along_the_path_and_extends_past_its_end() -> None:
    path = straight_path((1.0, 0.0), (0.0, 0.0))
    assert path.look_ahead(0.2, 0.3) == pytest.approx((0.5, 0.0))
    assert path.look_ahead(0.9, 0.3) == pytest.approx((-0.2, 0.0))


@settings(max_examples=100, deadline=None)
@given(st.floats(-2, 2), st.floats(-2, 2))
def test_no_path_sample_is_closer_than_the_closest_point(x: float, y: float) -> None:
    path = circle_path((0.3, 0.1), 0.7, start_angle_rad=0.4, sweep_rad=4.0)
    closest = path.closest_point(x, y)
    sample_distances = np.hypot(path.x_m - x, path.y_m - y)
    assert closest.distance_m <= sample_distances.min() + 1e-12


def test_csv_round_trip_keeps_every_sample(tmp_path: FilePath) -> None:
    path = circle_path((0.0, 0.0), 0.4, sweep_rad=2.0)
    target = tmp_path / "path.csv"
    save_path_csv(target, path)
    assert target.read_text().splitlines()[0] == "x_m,y_m,heading_rad"
    loaded = load_path_csv(target)
    np.testing.assert_allclose(loaded.x_m, path.x_m, atol=1e-6)
    np.testing.assert_allclose(loaded.heading_rad, path.heading_rad, atol=1e-6)


def test_malformed_csv_and_degenerate_paths_raise_planning_errors(tmp_path: FilePath) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("x_m,y_m,heading_rad\n1,2\n")
    with pytest.raises(PlanningError, match="line 2"):
        load_path_csv(bad)
    with pytest.raises(PlanningError, match="distinct"):
        Path(np.array([0.0, 0.0]), np.array([1.0, 1.0]), np.zeros(2))
    with pytest.raises(PlanningError):
        straight_path((0.0, 0.0), (0.0, 0.0))


def _hairpin() -> Path:
    # Out along y = 0 to x = 1.2, a U-turn of radius 5 mm, back along y = 0.01.
    out = np.linspace(0.0, 1.2, 121)
    back = np.linspace(1.2, 0.0, 121)[1:]
    xs = np.concatenate([out, back])
    ys = np.concatenate([np.zeros_like(out), np.full_like(back, 0.01)])
    heading = np.concatenate([np.zeros_like(out), np.full_like(back, math.pi)])
    return Path(xs, ys, heading)


def test_closest_point_within_an_arc_window_keeps_to_the_leg_being_followed() -> None:
    path = _hairpin()
    # At (0.6, 0.004) the outward leg (s = 0.6) is nearer than the return leg (s = 1.81).
    assert path.closest_point(0.6, 0.004).s_m == pytest.approx(0.6, abs=1e-6)
    back = path.closest_point(0.6, 0.004, s_range_m=(1.5, 2.1))
    assert back.s_m == pytest.approx(1.2 + 0.01 + 0.6, abs=0.02)
    assert abs(float(wrap_angle(back.heading_rad - math.pi))) < 1e-6
    assert back.distance_m == pytest.approx(0.006, abs=1e-6)
    # A window past the end or before the start still yields its end segment (the first
    # segment ends at s = 0.01).
    assert path.closest_point(0.0, 0.0, s_range_m=(10.0, 11.0)).s_m == pytest.approx(
        path.length_m)
    assert path.closest_point(1.0, 0.0, s_range_m=(-1.0, 0.0)).s_m == pytest.approx(
        0.01, abs=1e-6)
