"""The grid planner: no local minima, so it docks from where the APF is trapped."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning.apf import distance_to_box, distance_to_semicircle, dock_boxes
from planning.errors import PlanningError, PlanningFailedError
from planning.grid import GridPlanner
from planning.planners import plan_path
from planning.world import WorldConfig
from tags.frames import wrap_angle


@pytest.fixture(scope="module")
def planner(world: WorldConfig) -> GridPlanner:
    return GridPlanner(world)


@pytest.mark.parametrize("start", [(0.0, 2.5), (0.0, -2.5), (-0.3, 1.5), (1.5, 1.0),
                                   (1.9, -2.4)])
def test_grid_path_reaches_the_dock_even_from_apf_local_minima(
        world: WorldConfig, planner: GridPlanner, start: tuple[float, float]) -> None:
    if start in ((0.0, 2.5), (-0.3, 1.5)):
        with pytest.raises(PlanningFailedError):
            plan_path(world, (*start, 0.0), planner="apf")
    path = planner.plan(*start)
    assert (path.x_m[0], path.y_m[0]) == pytest.approx(start)
    assert path.end_pose[:2] == (0.0, 0.0)
    assert abs(wrap_angle(path.end_pose[2] - math.pi)) < 1e-9
    tail = path.s_m > path.length_m - 0.3
    assert np.all(np.abs(path.y_m[tail]) < 0.05)
    for x, y in zip(path.x_m, path.y_m):
        for obstacle in world.obstacles:
            assert distance_to_semicircle(x, y, obstacle)[0] > 0.0
        for box in dock_boxes(world):
            assert distance_to_box(x, y, box)[0] > 0.0
    assert np.max(np.abs(path.curvature_1pm)) < 8.0


def test_grid_planner_is_registered_and_rejects_blocked_starts(world: WorldConfig,
                                                              planner: GridPlanner) -> None:
    assert plan_path(world, (1.0, 0.0, math.pi), planner="grid").length_m == pytest.approx(
        1.0, abs=0.02)
    with pytest.raises(PlanningError, match="obstacle or the dock"):
        planner.plan(0.1, 0.6)
    with pytest.raises(PlanningError, match="outside the pool"):
        planner.plan(2.5, 0.0)
