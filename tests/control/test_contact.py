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


def _touches(outline: np.ndarray, walls: Walls) -> bool:
    """Whether any hull probe point is outside the pool or inside a block (brute force)."""
    outside = ((outline[:, 0] < walls.x_min_m) | (outline[:, 0] > walls.x_max_m)
               | (outline[:, 1] < walls.y_min_m) | (outline[:, 1] > walls.y_max_m))
    inside = [(box.x_min_m < outline[:, 0]) & (outline[:, 0] < box.x_max_m)
              & (box.y_min_m < outline[:, 1]) & (outline[:, 1] < box.y_max_m)
              for box in walls.boxes]
    return bool(outside.any() or np.any(inside))


def test_the_cheap_rejection_never_hides_a_contact(boat: BoatConfig,
                                                   world: WorldConfig) -> None:
    # find_contacts skips the outline when the hull's extent is clear of every wall; any
    # pose whose outline pokes into a wall or block must still report a contact. Poses are
    # drawn where the rejection is decided: near the pool walls and the dock's blocks, at
    # every heading.
    from control.contact import hull_outline_m

    walls = walls_from_world(world)
    rng = np.random.default_rng(3)
    reach = 0.5 * math.hypot(boat.length_m, boat.beam_m)
    touching = 0
    for _ in range(4000):
        x = float(rng.uniform(walls.x_min_m - 0.05, walls.x_max_m + 0.05))
        y = float(rng.uniform(walls.y_min_m - 0.05, walls.y_max_m + 0.05))
        psi = float(rng.uniform(-math.pi, math.pi))
        near = (min(x - walls.x_min_m, walls.x_max_m - x, y - walls.y_min_m,
                    walls.y_max_m - y) < reach
                or any(box.x_min_m - reach < x < box.x_max_m + reach
                       and box.y_min_m - reach < y < box.y_max_m + reach
                       for box in walls.boxes))
        if not near:
            continue
        outline = hull_outline_m(x, y, psi, boat.length_m, boat.beam_m)
        expected = _touches(outline, walls)
        touching += expected
        if expected:
            assert find_contacts(x, y, psi, boat.length_m, boat.beam_m, walls), (x, y, psi)
    assert touching > 200
