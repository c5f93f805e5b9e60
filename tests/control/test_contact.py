"""Hull-wall contact: boats stop at the pool walls and the dock, clear hulls are untouched."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.boat import BoatConfig
from control.contact import Walls, find_contacts, resolve_wall_contact, walls_from_world
from control.controllers import make_controller
from control.dynamics import base_to_cg, cg_to_base
from control.simulate import SimResult, simulate_closed_loop
from control.state import PlanarState
from planning.path import Path, straight_path
from planning.planners import plan_path
from planning.world import WorldConfig


class _FullAhead:
    """Constant surge force, no torque: drives straight at whatever is ahead."""

    name = "full-ahead"

    def compute(self, state: PlanarState, path: Path) -> tuple[float, float]:
        del state, path
        return 2.0, 0.0


def _hull_extent_m(result: SimResult, boat: BoatConfig, index: int) -> tuple[float, float,
                                                                          float, float]:
    """Return (x_min, x_max, y_min, y_max) of the hull rectangle at a row."""
    x, y, psi = result.x_m[index], result.y_m[index], result.psi_rad[index]
    c, s = math.cos(psi), math.sin(psi)
    half_l, half_b = 0.5 * boat.length_m, 0.5 * boat.beam_m
    corners = [(x + c * a - s * b, y + s * a + c * b)
               for a in (-half_l, half_l) for b in (-half_b, half_b)]
    xs, ys = zip(*corners)
    return min(xs), max(xs), min(ys), max(ys)


def _drive(boat: BoatConfig, world: WorldConfig, start: tuple[float, float, float],
           duration_s: float = 8.0) -> SimResult:
    path = straight_path(start[:2], (start[0] + math.cos(start[2]),
                                     start[1] + math.sin(start[2])))
    return simulate_closed_loop(boat, path, _FullAhead(), start, duration_s,
                                ideal_actuators=True, stop_when_docked=False,
                                walls=walls_from_world(world))


def test_a_boat_driven_at_the_far_pool_wall_stops_at_it(boat: BoatConfig,
                                                       world: WorldConfig) -> None:
    result = _drive(boat, world, (1.2, 1.0, 0.0))
    extents = np.array([_hull_extent_m(result, boat, i) for i in range(len(result))])
    assert result.wall_contact.any()
    assert extents[:, 1].max() <= world.pool.x_max_m + 2e-3
    # Pinned against the wall: no speed left into it, the hull touching it.
    assert abs(result.u_mps[-1]) < 0.02
    assert extents[-1, 1] == pytest.approx(world.pool.x_max_m, abs=2e-3)


def test_a_boat_that_misses_the_berth_stops_at_the_dock_face(boat: BoatConfig,
                                                           world: WorldConfig) -> None:
    # Bow first at the +y dock block (x from back_x to 0, 0.2 <= y <= 0.6).
    result = _drive(boat, world, (0.8, 0.4, math.pi))
    extents = np.array([_hull_extent_m(result, boat, i) for i in range(len(result))])
    front = world.dock.back_x_m + world.dock.finger_length_m
    assert extents[:, 0].min() >= front - 2e-3
    assert abs(result.u_mps[-1]) < 0.02


def test_a_boat_driven_up_the_berth_stops_at_its_back_wall(boat: BoatConfig,
                                                         world: WorldConfig) -> None:
    result = _drive(boat, world, (0.6, 0.0, math.pi))
    extents = np.array([_hull_extent_m(result, boat, i) for i in range(len(result))])
    assert extents[:, 0].min() >= world.dock.back_x_m - 2e-3
    assert extents[-1, 0] == pytest.approx(world.dock.back_x_m, abs=2e-3)


def test_contact_removes_the_velocity_into_the_wall_and_keeps_the_hull_out(
        boat: BoatConfig) -> None:
    walls = Walls(-1.0, 1.0, -1.0, 1.0, friction=0.2)
    # Heading +x, the bow 1 cm through the x = 1 wall, moving into it and along it.
    x_base = 1.0 - 0.5 * boat.length_m + 0.01
    state_cg = base_to_cg(np.array([x_base, 0.0, 0.0, 0.3, 0.2, 0.0]), boat)
    after, touched = resolve_wall_contact(state_cg, boat, walls)
    base = cg_to_base(after, boat)
    assert touched
    assert find_contacts(base[0], base[1], base[2], boat.length_m, boat.beam_m, walls) == []
    assert base[0] + 0.5 * boat.length_m == pytest.approx(1.0, abs=1e-9)
    # The bow corners no longer move into the wall, and do not bounce off it (inelastic).
    for side in (-1.0, 1.0):
        corner_speed_mps = base[3] - side * base[5] * 0.5 * boat.beam_m
        assert -2e-3 < corner_speed_mps < 1e-6
    # Friction slows the sliding but does not stop it.
    assert 0.0 < base[4] < 0.2


def test_a_hull_clear_of_every_wall_is_returned_unchanged(boat: BoatConfig,
                                                        world: WorldConfig) -> None:
    state_cg = base_to_cg(np.array([1.0, 0.5, 0.3, 0.2, 0.0, 0.1]), boat)
    after, touched = resolve_wall_contact(state_cg, boat, walls_from_world(world))
    assert not touched and after is state_cg


def test_a_docked_boat_in_the_berth_touches_nothing(boat: BoatConfig,
                                                  world: WorldConfig) -> None:
    assert find_contacts(0.0, 0.0, math.pi, boat.length_m, boat.beam_m,
                         walls_from_world(world)) == []


def test_a_docking_run_that_never_touches_a_wall_is_identical_with_walls(
        boat: BoatConfig, world: WorldConfig) -> None:
    start = (1.5, 1.0, 0.0)
    path = plan_path(world, start)
    start = (1.5, 1.0, float(path.heading_rad[0]))
    controller = make_controller("path-following")
    free = simulate_closed_loop(boat, path, controller, start, 30.0)
    walled = simulate_closed_loop(boat, path, controller, start, 30.0,
                                  walls=walls_from_world(world))
    assert free.docked and not walled.wall_contact.any()
    assert np.array_equal(free.x_m, walled.x_m) and np.array_equal(free.psi_rad,
                                                                   walled.psi_rad)
