"""A planner without local minima: least-cost search over a grid of the pool ("grid").

The thesis suggests "a global optimization approach could be more resilient" than its
gradient descent. This planner keeps the thesis's field as a *cost* instead of following
its gradient: Dijkstra finds the path that minimises

    integral of (1 + w_align A y^2 + w_obs U_rep(x, y)) ds

over an 8-connected grid, where A y^2 is the thesis's alignment term (pull onto the dock
axis early) and U_rep the same semicircle/dock/wall repulsion as the APF. Cells inside an
obstacle or the dock are blocked, and the last `funnel_length_m` before the dock may only
be entered inside a narrow wedge about the axis, so the path arrives heading pi. Dijkstra
on a connected grid always reaches the goal, so the (0, 2.5) start that traps the APF
succeeds; a start cut off from the dock raises PlanningFailedError.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from planning.apf import (
    DOCK_POSE,
    ApfParams,
    distance_to_box,
    distance_to_semicircle,
    dock_boxes,
    repulsion_potential,
    smoothed_path,
)
from planning.errors import PlanningError, PlanningFailedError
from planning.path import Path
from planning.world import WorldConfig
from tags.types import FloatArray

__all__ = ["GridParams", "GridPlanner"]


@dataclass(frozen=True)
class GridParams:
    """Grid and cost settings.

    Attributes:
        cell_m: grid spacing, m.
        alignment_weight: w_align on A y^2 (A from ApfParams).
        repulsion_weight: w_obs on the repulsive potentials.
        obstacle_margin_m: cells closer than this to an obstacle or the dock are blocked, m.
        funnel_length_m: length of the final approach wedge, m.
        funnel_half_width_m: wedge half width at its mouth, m (it narrows to 0.02 m).
        smoothing_m: moving-average window of the published path, m.
    """

    cell_m: float = 0.02
    alignment_weight: float = 1.0
    repulsion_weight: float = 0.5
    obstacle_margin_m: float = 0.03
    funnel_length_m: float = 0.4
    funnel_half_width_m: float = 0.12
    smoothing_m: float = 0.3


class GridPlanner:
    """Least-cost grid search from a start to the docked pose.

    Args:
        world: pool, dock and virtual obstacles.
        params: grid settings.
        field: the APF parameters whose alignment and repulsion terms shape the cost.
    """

    name = "grid"

    def __init__(self, world: WorldConfig, params: GridParams | None = None,
                 field: ApfParams | None = None) -> None:
        self.world = world
        self.params = params or GridParams()
        self.field = field or ApfParams()
        pool, cell = world.pool, self.params.cell_m
        # Cell centres on multiples of the spacing, so one sits exactly on the dock (0, 0).
        self.xs = cell * np.arange(math.ceil(pool.x_min_m / cell),
                                   math.floor(pool.x_max_m / cell) + 1)
        self.ys = cell * np.arange(math.ceil(pool.y_min_m / cell),
                                   math.floor(pool.y_max_m / cell) + 1)
        self.density, self.blocked = self._cost_field()

    def _cost_field(self) -> tuple[FloatArray, np.ndarray]:
        """Return (cost density, blocked mask) on the (len(xs), len(ys)) grid."""
        p, f, world = self.params, self.field, self.world
        gain, reach = f.obstacle_gain, f.obstacle_influence_m
        density = np.ones((len(self.xs), len(self.ys)))
        blocked = np.zeros_like(density, dtype=bool)
        pool = world.pool
        for i, x in enumerate(self.xs):
            for j, y in enumerate(self.ys):
                repulsion = 0.0
                for obstacle in world.obstacles:
                    rho = distance_to_semicircle(x, y, obstacle)[0]
                    blocked[i, j] |= rho <= p.obstacle_margin_m
                    repulsion += repulsion_potential(rho, gain, reach)[0]
                for box in dock_boxes(world):
                    rho = distance_to_box(x, y, box)[0]
                    blocked[i, j] |= rho <= p.obstacle_margin_m
                    repulsion += repulsion_potential(rho, gain, reach)[0]
                if pool.inflation_m > 0:
                    for rho in (x - pool.x_min_m, pool.x_max_m - x, y - pool.y_min_m,
                                pool.y_max_m - y):
                        repulsion += repulsion_potential(rho, f.wall_gain, pool.inflation_m)[0]
                if 0.0 <= x < p.funnel_length_m and abs(y) < 2 * p.funnel_half_width_m:
                    # Only the wedge about the dock axis is open in the final approach.
                    half = 0.02 + (p.funnel_half_width_m - 0.02) * x / p.funnel_length_m
                    blocked[i, j] |= abs(y) > half
                density[i, j] += (p.alignment_weight * f.alignment_a * y * y
                                  + p.repulsion_weight * repulsion)
        return density, blocked

    def _cell(self, x_m: float, y_m: float) -> tuple[int, int]:
        """Return the grid index of the cell holding (x, y)."""
        i = int(np.clip(np.searchsorted(self.xs, x_m), 0, len(self.xs) - 1))
        j = int(np.clip(np.searchsorted(self.ys, y_m), 0, len(self.ys) - 1))
        # searchsorted gives the right neighbour; pick the nearer centre.
        if i > 0 and abs(self.xs[i - 1] - x_m) < abs(self.xs[i] - x_m):
            i -= 1
        if j > 0 and abs(self.ys[j - 1] - y_m) < abs(self.ys[j] - y_m):
            j -= 1
        return i, j

    def plan(self, start_x_m: float, start_y_m: float, start_heading_rad: float = math.pi
             ) -> Path:
        """Return the least-cost path from (x, y) to the docked pose (0, 0, pi).

        Raises:
            PlanningError: if the start is outside the pool or on an obstacle.
            PlanningFailedError: if the start's cell is cut off from the dock.
        """
        del start_heading_rad
        if not self.world.pool.contains(start_x_m, start_y_m):
            raise PlanningError(f"start ({start_x_m:.2f}, {start_y_m:.2f}) is outside the pool")
        nx, ny = self.blocked.shape
        start = self._cell(start_x_m, start_y_m)
        goal = self._cell(DOCK_POSE[0], DOCK_POSE[1])
        if self.blocked[start]:
            raise PlanningError(f"start ({start_x_m:.2f}, {start_y_m:.2f}) is on or next to an "
                                "obstacle or the dock")
        free = ~self.blocked
        free[goal] = True
        index = np.arange(nx * ny).reshape(nx, ny)
        rows, cols, weights = [], [], []
        for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
            i0, i1 = max(0, -di), nx - max(0, di)
            j0, j1 = max(0, -dj), ny - max(0, dj)
            a = index[i0:i1, j0:j1].ravel()
            b = index[i0 + di:i1 + di, j0 + dj:j1 + dj].ravel()
            ok = free.ravel()[a] & free.ravel()[b]
            length = self.params.cell_m * math.hypot(di, dj)
            cost = length * 0.5 * (self.density.ravel()[a] + self.density.ravel()[b])
            rows += [a[ok], b[ok]]
            cols += [b[ok], a[ok]]
            weights += [cost[ok], cost[ok]]
        graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows),
                                                      np.concatenate(cols))),
                           shape=(nx * ny, nx * ny)).tocsr()
        distances, predecessors = dijkstra(graph, indices=int(index[goal]),
                                           return_predecessors=True)
        node = int(index[start])
        if not math.isfinite(float(distances[node])):
            raise PlanningFailedError(f"grid planner: no free route from ({start_x_m:.2f}, "
                                      f"{start_y_m:.2f}) to the dock")
        cells = [node]
        while cells[-1] != index[goal]:
            cells.append(int(predecessors[cells[-1]]))
        ii, jj = np.unravel_index(np.array(cells), (nx, ny))
        xy = np.column_stack([self.xs[ii], self.ys[jj]])
        xy[0] = (start_x_m, start_y_m)
        xy[-1] = DOCK_POSE[:2]
        return self._publish(xy)

    def _publish(self, xy: FloatArray) -> Path:
        """Return the cell chain as a smoothed Path ending exactly at the dock."""
        return smoothed_path(xy, 0.01, self.params.smoothing_m, DOCK_POSE[2])
