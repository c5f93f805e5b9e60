"""The thesis's potential-field planner: it reaches the dock, and fails loudly at (0, 2.5)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning.apf import ApfPlanner, apf_gradient, apf_potential, distance_to_semicircle
from planning.errors import PlanningError, PlanningFailedError
from planning.planners import PLANNERS, plan_path
from planning.world import SemicircleObstacle, WorldConfig
from tags.frames import wrap_angle

TYPICAL_STARTS = [(1.5, 1.0), (1.5, -1.0), (1.8, 2.2), (0.3, 1.5), (1.0, 0.0), (0.5, -2.2),
                  (1.9, -2.4)]


@pytest.mark.parametrize("start", TYPICAL_STARTS)
def test_apf_path_ends_docked_at_the_origin_facing_pi(world: WorldConfig,
                                                      start: tuple[float, float]) -> None:
    path = plan_path(world, (*start, 0.0), planner="apf")
    assert (path.x_m[0], path.y_m[0]) == pytest.approx(start)
    x, y, heading = path.end_pose
    assert (x, y) == (0.0, 0.0)
    assert abs(wrap_angle(heading - math.pi)) < 1e-9
    # The last 20 cm come straight in along the dock's axis.
    tail = path.s_m > path.length_m - 0.2
    assert np.all(np.abs(path.y_m[tail]) < 0.03)
    assert np.all(np.abs(wrap_angle(path.heading_rad[tail] - math.pi)) < 0.2)


@pytest.mark.parametrize("start", TYPICAL_STARTS)
def test_apf_path_stays_out_of_the_obstacles_and_inside_the_pool(
        world: WorldConfig, start: tuple[float, float]) -> None:
    path = plan_path(world, (*start, 0.0))
    for x, y in zip(path.x_m, path.y_m):
        assert world.pool.contains(x, y)
        for obstacle in world.obstacles:
            assert distance_to_semicircle(x, y, obstacle)[0] > 0.02


def test_apf_path_descends_the_potential(world: WorldConfig) -> None:
    planner = ApfPlanner(world)
    path = planner.plan(1.5, 1.0)
    values = [apf_potential(x, y, world, planner.params) for x, y in zip(path.x_m, path.y_m)]
    assert values[-1] < values[0]
    assert np.all(np.diff(values) < 1e-3)  # smoothing may bump it by a hair, never climb


def test_start_at_0_2p5_is_trapped_and_reported_with_where_it_stalled(world: WorldConfig
                                                                      ) -> None:
    with pytest.raises(PlanningFailedError, match=r"local minimum at \(0\.000, 1\.0\d\d\)"):
        plan_path(world, (0.0, 2.5, -math.pi / 2))
    with pytest.raises(PlanningFailedError, match="local minimum"):
        plan_path(world, (0.0, -2.5, math.pi / 2))


def test_the_trap_is_an_equilibrium_of_the_field_above_the_obstacle(world: WorldConfig
                                                                    ) -> None:
    planner = ApfPlanner(world)
    gx, gy = apf_gradient(0.0, 1.2, world, planner.params)
    assert gx == 0.0 and gy > 0  # nothing ever pushes the descent off the x = 0 line
    gx, gy = apf_gradient(0.0, 1.0, world, planner.params)
    assert gx == 0.0 and gy < 0  # ... and the obstacle pushes back below the stall point


def test_starts_outside_the_pool_or_in_an_obstacle_are_rejected(world: WorldConfig) -> None:
    with pytest.raises(PlanningError, match="outside the pool"):
        plan_path(world, (3.0, 0.0, 0.0))
    with pytest.raises(PlanningError, match="inside the virtual obstacle"):
        plan_path(world, (0.1, 0.6, 0.0))
    with pytest.raises(PlanningError, match="unknown planner"):
        plan_path(world, (1.0, 0.0, 0.0), planner="teleport")
    assert "apf" in PLANNERS


def test_semicircle_distance_is_zero_inside_and_flat_behind() -> None:
    obstacle = SemicircleObstacle(0.0, 0.6, 0.35)
    assert distance_to_semicircle(0.1, 0.6, obstacle)[0] == 0.0
    assert distance_to_semicircle(0.0, 1.2, obstacle)[0] == pytest.approx(0.25)
    rho, ux, uy = distance_to_semicircle(-0.2, 0.6, obstacle)  # behind the flat side
    assert (rho, ux, uy) == pytest.approx((0.2, -1.0, 0.0))
