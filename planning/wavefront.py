"""The default docking planner: a wavefront distance field with hull clearance ("wavefront").

One Dijkstra wave on an 8-connected grid of the pool, run *outward from the approach
point* A = (approach_m, 0) on the dock axis, gives every free cell its cost-to-go and a
successor; descending it from any connected cell reaches A, so there are no local minima
(unlike the APF, whose (0, 2.5) start stalls). The wave is computed once per planner and
reused, so replanning from wherever the boat was pushed is a table walk.

Clearance is the hull's, not a point's: a cell is blocked when base_link there would be
closer than `hard_clearance_m` (half the beam plus a margin) to a pool wall or the dock
blocks, and cells closer than `soft_clearance_m` (the hull's half diagonal plus margin,
what a turn on the spot sweeps) cost more, so paths keep off the walls wherever the pool
allows. The cell chain is shortened by string pulling (a segment is accepted while every
point of it keeps the hard clearance), the corners are rounded with circular fillets of
at most `turn_radius_m` (the curvature the controller is asked to follow is bounded by
1/turn_radius; the boat itself can turn on the spot, so a start facing away needs no
room), and the straight final approach A -> (0, 0) along heading pi is appended: the
boat arrives aligned with the berth. The region in front of the berth closer than A is
closed to the wave so every path enters the approach from seaward.

Starts already in that region leave to A first, turn there and come in along the axis.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from planning.apf import DOCK_POSE, dock_boxes
from planning.errors import PlanningError, PlanningFailedError
from planning.path import Path
from planning.world import WorldConfig
from tags.types import FloatArray

__all__ = ["WavefrontParams", "WavefrontPlanner"]


@dataclass(frozen=True)
class WavefrontParams:
    """Grid, clearance and smoothing settings.

    Attributes:
        cell_m: grid spacing, m.
        hard_clearance_m: base_link never planned closer than this to a wall, m.
        soft_clearance_m: closer than this costs extra, m.
        clearance_weight: extra cost per metre inside the soft band (dimensionless).
        approach_m: distance of the approach point A from the dock mouth, m.
        corridor_half_width_m: half width of the closed region in front of the berth, m.
        turn_radius_m: largest fillet radius at polyline corners, m.
        spin_turn_rad: corners turning more than this stay sharp (stop and spin), rad.
        spacing_m: spacing of the published path samples, m.
    """

    cell_m: float = 0.02
    hard_clearance_m: float = 0.17
    soft_clearance_m: float = 0.34
    clearance_weight: float = 6.0
    approach_m: float = 1.3
    corridor_half_width_m: float = 0.3
    turn_radius_m: float = 0.3
    spin_turn_rad: float = math.radians(45.0)
    spacing_m: float = 0.01


class WavefrontPlanner:
    """Plan from any free start to the docked pose (0, 0, pi) on a cached wavefront.

    Args:
        world: pool and dock.
        params: settings.
    """

    name = "wavefront"

    def __init__(self, world: WorldConfig, params: WavefrontParams | None = None) -> None:
        self.world = world
        self.params = params or WavefrontParams()
        p, pool = self.params, world.pool
        cell = p.cell_m
        self.xs = pool.x_min_m + cell * (0.5 + np.arange(round((pool.x_max_m - pool.x_min_m)
                                                                / cell)))
        self.ys = pool.y_min_m + cell * (0.5 + np.arange(round((pool.y_max_m - pool.y_min_m)
                                                                / cell)))
        gx, gy = np.meshgrid(self.xs, self.ys, indexing="ij")
        solid = np.zeros(gx.shape, dtype=bool)
        for x0, x1, y0, y1 in dock_boxes(world):
            solid |= (gx >= x0) & (gx <= x1) & (gy >= y0) & (gy <= y1)
        # Distance to the nearest solid cell or pool wall (the padded border is solid).
        padded = np.pad(~solid, 1, constant_values=False)
        edt = np.asarray(distance_transform_edt(padded), dtype=float)
        self.clearance_m: FloatArray = edt[1:-1, 1:-1] * cell - 0.5 * cell
        self.blocked = self.clearance_m < p.hard_clearance_m
        corridor = (gx < p.approach_m - 0.5 * cell) & (np.abs(gy) < p.corridor_half_width_m)
        self._wave_blocked = self.blocked | corridor
        self._goal = self._cell(p.approach_m, 0.0)
        self._wave_blocked[self._goal] = False
        self._distance, self._successor = self._wave()

    def _cell(self, x_m: float, y_m: float) -> tuple[int, int]:
        cell = self.params.cell_m
        i = int(np.clip(math.floor((x_m - self.world.pool.x_min_m) / cell), 0, len(self.xs) - 1))
        j = int(np.clip(math.floor((y_m - self.world.pool.y_min_m) / cell), 0, len(self.ys) - 1))
        return i, j

    def _wave(self) -> tuple[FloatArray, np.ndarray]:
        """Run Dijkstra from A over the free cells; return cost-to-go and successors."""
        p = self.params
        nx, ny = self.blocked.shape
        free = ~self._wave_blocked
        soft = np.clip(p.soft_clearance_m - self.clearance_m, 0.0, None)
        density = (1.0 + p.clearance_weight * soft / p.soft_clearance_m).ravel()
        index = np.arange(nx * ny).reshape(nx, ny)
        rows, cols, weights = [], [], []
        for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
            i0, i1 = max(0, -di), nx - max(0, di)
            j0, j1 = max(0, -dj), ny - max(0, dj)
            a = index[i0:i1, j0:j1].ravel()
            b = index[i0 + di:i1 + di, j0 + dj:j1 + dj].ravel()
            ok = free.ravel()[a] & free.ravel()[b]
            cost = p.cell_m * math.hypot(di, dj) * 0.5 * (density[a] + density[b])
            rows += [a[ok], b[ok]]
            cols += [b[ok], a[ok]]
            weights += [cost[ok], cost[ok]]
        graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows),
                                                      np.concatenate(cols))),
                           shape=(nx * ny, nx * ny)).tocsr()
        distance, predecessor = dijkstra(graph, indices=int(index[self._goal]),
                                         return_predecessors=True)
        return distance.reshape(nx, ny), predecessor

    def cost_to_go(self, x_m: float, y_m: float) -> float:
        """Return the wave's cost from (x, y) to the approach point (inf if cut off)."""
        return float(self._distance[self._cell(x_m, y_m)])

    def plan(self, start_x_m: float, start_y_m: float, start_heading_rad: float = math.pi
             ) -> Path:
        """Return a path from the start to (0, 0) arriving with heading pi.

        Raises:
            PlanningError: if the start is outside the pool.
            PlanningFailedError: if no free route joins the start to the approach.
        """
        p = self.params
        if not self.world.pool.contains(start_x_m, start_y_m):
            raise PlanningError(f"start ({start_x_m:.2f}, {start_y_m:.2f}) is outside the pool")
        goal_x, goal_y, _ = DOCK_POSE
        in_corridor = (start_x_m < p.approach_m and abs(start_y_m) < p.corridor_half_width_m)
        if in_corridor:
            # Out to A, spin, and in along the axis: a curve onto the axis from inside
            # the corridor is tighter than a moving hull turns (control/dockctl.py).
            return _polyline_path([(start_x_m, start_y_m), (p.approach_m, 0.0),
                                   (goal_x, goal_y)], p)
        chain = self._descend(start_x_m, start_y_m)
        vertices = self._string_pull(chain)
        vertices.append((goal_x, goal_y))
        return _polyline_path(vertices, p)

    def _descend(self, x_m: float, y_m: float) -> list[tuple[float, float]]:
        """Return the cell chain from the start's cell to A, start point first."""
        _nx, ny = self.blocked.shape
        start = self._cell(x_m, y_m)
        if not math.isfinite(float(self._distance[start])):
            start = self._nearest_reachable(start)
        node = start[0] * ny + start[1]
        goal = self._goal[0] * ny + self._goal[1]
        out = [(x_m, y_m)]
        while node != goal:
            node = int(self._successor[node])
            if node < 0:
                raise PlanningFailedError(f"wavefront: no route from ({x_m:.2f}, {y_m:.2f})")
            out.append((float(self.xs[node // ny]), float(self.ys[node % ny])))
        out[-1] = (self.params.approach_m, 0.0)
        return out

    def _nearest_reachable(self, cell: tuple[int, int]) -> tuple[int, int]:
        """Return the nearest cell the wave reached (a start closer to a wall than allowed)."""
        reach = np.isfinite(self._distance)
        if not reach.any():
            raise PlanningFailedError("wavefront: the approach point is cut off")
        ii, jj = np.nonzero(reach)
        k = int(np.argmin((ii - cell[0]) ** 2 + (jj - cell[1]) ** 2))
        if math.hypot(ii[k] - cell[0], jj[k] - cell[1]) * self.params.cell_m > 0.5:
            raise PlanningFailedError("wavefront: the start is cut off from the dock")
        return int(ii[k]), int(jj[k])

    def _segment_clear(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        count = max(2, math.ceil(length / (0.5 * self.params.cell_m)))
        for t in np.linspace(0.0, 1.0, count):
            cell = self._cell(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
            if self._wave_blocked[cell] and cell != self._goal:
                return False
        return True

    def _string_pull(self, chain: list[tuple[float, float]]) -> list[tuple[float, float]]:
        """Shorten the chain: keep a vertex only where the straight shortcut hits clearance."""
        out = [chain[0]]
        i = 0
        while i < len(chain) - 1:
            j = len(chain) - 1
            # The start may sit inside the soft band or even the hard one: leave it by the
            # chain's own first steps rather than judging shortcuts from there.
            while j > i + 1 and not self._segment_clear(chain[i], chain[j]):
                j = max(i + 1, j - max(1, (j - i) // 8))
            out.append(chain[j])
            i = j
        return out


def _polyline_path(vertices: list[tuple[float, float]], params: WavefrontParams) -> Path:
    """Return the polyline with filleted corners as a Path sampled every spacing_m."""
    pts = [np.asarray(v, dtype=float) for v in vertices]
    pts = [q for k, q in enumerate(pts) if k == 0 or np.linalg.norm(q - pts[k - 1]) > 1e-6]
    if len(pts) < 2:
        raise PlanningFailedError("wavefront: start and goal coincide")
    samples: list[FloatArray] = [pts[0]]
    for k in range(1, len(pts) - 1):
        prev, here, nxt = pts[k - 1], pts[k], pts[k + 1]
        d_in, d_out = here - prev, nxt - here
        l_in, l_out = float(np.linalg.norm(d_in)), float(np.linalg.norm(d_out))
        u_in, u_out = d_in / l_in, d_out / l_out
        turn = math.atan2(u_in[0] * u_out[1] - u_in[1] * u_out[0], float(u_in @ u_out))
        if abs(turn) < 1e-3:
            continue
        if abs(turn) > params.spin_turn_rad:
            # A moving boat turns no tighter than ~0.3 m at any speed (control/dockctl.py):
            # sharper corners are kept sharp; the controller stops on them and spins.
            samples.append(here)
            continue
        # Fillet tangent length R tan(|turn|/2), at most half of each neighbouring leg.
        tangent = min(0.5 * l_in, 0.5 * l_out,
                      params.turn_radius_m * math.tan(0.5 * abs(turn)))
        radius = tangent / math.tan(0.5 * abs(turn))
        p_in = here - u_in * tangent
        normal = np.array([-u_in[1], u_in[0]]) * math.copysign(1.0, turn)
        centre = p_in + normal * radius
        start_angle = math.atan2(p_in[1] - centre[1], p_in[0] - centre[0])
        count = max(2, math.ceil(radius * abs(turn) / params.spacing_m))
        for a in np.linspace(0.0, turn, count):
            samples.append(centre + radius * np.array([math.cos(start_angle + a),
                                                       math.sin(start_angle + a)]))
    samples.append(pts[-1])
    dense: list[FloatArray] = [samples[0]]
    for a, b in itertools.pairwise(samples):
        length = float(np.linalg.norm(b - a))
        if length < 1e-9:
            continue
        n = max(1, math.ceil(length / params.spacing_m))
        for t in np.linspace(0.0, 1.0, n + 1)[1:]:
            dense.append(a + t * (b - a))
    xy = np.array(dense)
    keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-6])
    xy = xy[keep]
    d = np.diff(xy, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    heading = np.concatenate([heading, [heading[-1]]])
    heading[-1] = DOCK_POSE[2] if np.allclose(xy[-1], DOCK_POSE[:2]) else heading[-1]
    # Uniform spacing: the fillet/line joins leave sub-millimetre steps whose tangent
    # differences would read as huge curvature.
    return Path(xy[:, 0], xy[:, 1], heading).resampled(params.spacing_m)

