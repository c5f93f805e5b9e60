"""The crab angle (control/crab.py) and the docking controller's use of it at low speed."""

from __future__ import annotations

import math

import pytest

from control.boat import load_boat
from control.controllers import make_docking_controller
from control.crab import crab_heading
from control.dockctl import DockController
from control.state import PlanarState
from planning.path import straight_path
from planning.world import default_dataset_dir
from tags.frames import wrap_angle

BOAT = load_boat(default_dataset_dir() / "boat.yaml")
APPROACH = straight_path((1.5, 0.0), (0.0, 0.0))


def _ground_course(heading_rad: float, water_speed_mps: float,
                   current_xy_mps: tuple[float, float], reverse: bool = False) -> float:
    """Return the course over ground of a hull moving through the water along its axis."""
    sign = -1.0 if reverse else 1.0
    vx = sign * water_speed_mps * math.cos(heading_rad) + current_xy_mps[0]
    vy = sign * water_speed_mps * math.sin(heading_rad) + current_xy_mps[1]
    return math.atan2(vy, vx)


@pytest.mark.parametrize("reverse", [False, True])
def test_a_hull_along_the_crab_heading_makes_the_wanted_course_over_ground(
        reverse: bool) -> None:
    current = (0.02, -0.05)
    course, speed = math.radians(170.0), 0.12
    heading = crab_heading(course, speed, current, math.radians(60.0), reverse=reverse)
    # The water speed that the heading implies: |V (cos chi, sin chi) - c|.
    water = math.hypot(speed * math.cos(course) - current[0],
                       speed * math.sin(course) - current[1])
    made = _ground_course(heading, water, current, reverse)
    assert float(wrap_angle(made - course)) == pytest.approx(0.0, abs=1e-9)
    # Into the current: it pushes left of the course (toward -y here), so the bow going
    # ahead, or the stern reversing, turns right of it, by atan(0.05 / 0.12) or so.
    crab = float(wrap_angle(heading - course - (math.pi if reverse else 0.0)))
    assert crab < -0.25


def test_the_crab_is_limited_and_still_water_asks_for_none() -> None:
    course = math.pi
    assert crab_heading(course, 0.1, (0.0, 0.0), 0.5) == pytest.approx(course)
    # A current faster than the boat across its course: the limit holds, toward the current.
    heading = crab_heading(course, 0.05, (0.0, 0.2), 0.5)
    assert float(wrap_angle(heading - course)) == pytest.approx(0.5)
    # Inside the deadband the estimate is taken for still water.
    assert crab_heading(course, 0.1, (0.0, 0.004), 0.5, deadband_mps=0.005) \
        == pytest.approx(course)


def test_a_boat_at_rest_in_a_cross_current_aims_its_bow_into_it() -> None:
    # At rest on the axis 1 m out, current 5 cm/s toward +y: the low-speed reference
    # must point the bow so that at cruise speed the ground track is the path, i.e.
    # atan(c_eff / V) toward -y of the axis heading pi, i.e. counter-clockwise (c_eff
    # after the deadband).
    controller = make_docking_controller("dock", BOAT, 0.05)
    assert isinstance(controller, DockController)
    controller.observer.current_xy_mps = (0.0, 0.05)
    controller.compute(PlanarState(1.0, 0.0, math.pi), APPROACH, 0.0)
    g = controller.gains
    offset = float(wrap_angle(controller.debug[0] - math.pi))
    # LOS to the carrot on the path ahead is the axis itself here.
    expected = math.atan2(0.05 - g.crab_deadband_mps, g.cruise_speed_mps)
    assert offset == pytest.approx(expected, abs=0.01)
