"""The thesis's artificial-potential-field planner ("Path Generation").

Potential (map frame, metres):

    U(x, y) = x^2 + A y^2                                  A = 5: align with the dock
            + sum_obstacles eta_o/2 (1/rho - 1/rho_o)^2    rho < rho_o (semicircles)
            + sum_walls     eta_w/2 (1/rho - 1/rho_w)^2    rho < rho_w = pool inflation
            + sum_dock      eta_o/2 (1/rho - 1/rho_o)^2    the dock's two solid blocks

The dock blocks (x in [back_x, 0], half_width <= |y| <= face_half_width) are our addition:
without them a start beside the dock (x < 0) descends straight through the dock.
The descent polyline is smoothed with a short moving average before publishing, so the
curvature the controller's K3 term sees stays bounded where the field bends sharply.

The path is plain gradient descent on U with a fixed step length, so its samples are
[x_d, y_d, theta_d] with theta_d the descent direction (the path tangent). The thesis
prints theta_d = atan(-x_d / (-A y_d)); taken literally that is the angle from the *y*
axis (it gives -pi/2, not pi, on the approach line y = 0), so we use the tangent of the
descent direction, atan2(-dU/dy, -dU/dx), which is pi at the dock as its constraints ask.

Gradient descent stalls where the attractive and repulsive gradients cancel. The thesis
names the start (0, 2.5): on the line x = 0 every x-gradient is exactly zero, so the
descent runs straight down onto the obstacle centred at (0, 0.6) and stops at its edge.
We detect that (too little net progress over a window of steps, or a vanishing gradient
away from the goal) and raise `PlanningFailedError` saying where it stalled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planning.errors import PlanningError, PlanningFailedError
from planning.path import Path
from planning.world import Pool, SemicircleObstacle, WorldConfig
from tags.types import FloatArray

__all__ = ["DOCK_POSE", "ApfParams", "ApfPlanner", "apf_gradient", "apf_potential",
           "distance_to_box", "distance_to_semicircle", "dock_boxes", "repulsion_potential",
           "smooth_polyline", "tangent_heading"]

DOCK_POSE = (0.0, 0.0, math.pi)
"""The docked pose (x m, y m, heading rad) every plan ends at."""


@dataclass(frozen=True)
class ApfParams:
    """Shape and descent parameters of the potential field.

    Attributes:
        alignment_a: A of f = x^2 + A y^2 (thesis: 5).
        obstacle_gain: eta_o of the semicircle repulsion, m^2... (units of U times m^2).
        obstacle_influence_m: rho_o, distance beyond which obstacles do not repel, m.
        wall_gain: eta_w of the wall repulsion.
        step_m: gradient-descent step length, m.
        output_spacing_m: spacing of the published path samples, m.
        goal_tolerance_m: the descent ends once this close to the dock, m.
        stall_window_steps: window over which progress is measured, steps.
        stall_progress_m: less net motion than this over the window is a stall, m.
        max_length_m: give up after this much path, m.
        smoothing_m: moving-average window applied to the published path, m (0: none).
    """

    alignment_a: float = 5.0
    obstacle_gain: float = 0.05
    obstacle_influence_m: float = 0.2
    wall_gain: float = 0.05
    step_m: float = 0.005
    output_spacing_m: float = 0.01
    goal_tolerance_m: float = 0.01
    stall_window_steps: int = 100
    stall_progress_m: float = 0.05
    max_length_m: float = 30.0
    smoothing_m: float = 0.1


def distance_to_semicircle(x_m: float, y_m: float, obstacle: SemicircleObstacle
                           ) -> tuple[float, float, float]:
    """Return (distance m, unit gradient x, y) from a point to a pool-side half disc.

    The half disc is {|p - c| <= R, x >= c_x}; inside it the distance is 0 and the
    gradient points away from the centre.
    """
    cx, cy, radius = obstacle.centre_x_m, obstacle.centre_y_m, obstacle.radius_m
    dx, dy = x_m - cx, y_m - cy
    if x_m >= cx:
        norm = math.hypot(dx, dy)
        if norm <= radius:
            return 0.0, (dx / norm if norm > 0 else 1.0), (dy / norm if norm > 0 else 0.0)
        # Nearest point on the arc lies on the ray from the centre.
        return norm - radius, dx / norm, dy / norm
    # Behind the flat side: the nearest point is on the diameter x = c_x (or its ends).
    qy = min(max(y_m, cy - radius), cy + radius)
    ex, ey = x_m - cx, y_m - qy
    norm = math.hypot(ex, ey)
    return norm, ex / norm, ey / norm


def distance_to_box(x_m: float, y_m: float, box: tuple[float, float, float, float]
                    ) -> tuple[float, float, float]:
    """Return (distance m, unit gradient x, y) from a point to a box (x0, x1, y0, y1)."""
    x0, x1, y0, y1 = box
    qx, qy = min(max(x_m, x0), x1), min(max(y_m, y0), y1)
    ex, ey = x_m - qx, y_m - qy
    norm = math.hypot(ex, ey)
    if norm == 0.0:
        # Inside: push out through the nearest face.
        faces = [(x_m - x0, -1.0, 0.0), (x1 - x_m, 1.0, 0.0), (y_m - y0, 0.0, -1.0),
                 (y1 - y_m, 0.0, 1.0)]
        _, ux, uy = min(faces)
        return 0.0, ux, uy
    return norm, ex / norm, ey / norm


def dock_boxes(world: WorldConfig) -> list[tuple[float, float, float, float]]:
    """Return the dock's two solid blocks either side of the berth as (x0, x1, y0, y1)."""
    d = world.dock
    return [(d.back_x_m, 0.0, d.half_width_m, d.face_half_width_m),
            (d.back_x_m, 0.0, -d.face_half_width_m, -d.half_width_m)]


def repulsion_potential(rho_m: float, gain: float, influence_m: float) -> tuple[float, float]:
    """Return (potential, dU/drho) of eta/2 (1/rho - 1/rho0)^2 for rho < rho0."""
    if rho_m >= influence_m:
        return 0.0, 0.0
    # A point on (or beyond) a wall is clamped so the field stays finite.
    rho = max(rho_m, 1e-3)
    excess = 1.0 / rho - 1.0 / influence_m
    return 0.5 * gain * excess * excess, -gain * excess / (rho * rho)


def _wall_terms(pool: Pool) -> list[tuple[float, float, float]]:
    """Return each wall as (normal x, normal y, offset): rho = n . p - offset."""
    return [(1.0, 0.0, pool.x_min_m), (-1.0, 0.0, -pool.x_max_m),
            (0.0, 1.0, pool.y_min_m), (0.0, -1.0, -pool.y_max_m)]


def apf_potential(x_m: float, y_m: float, world: WorldConfig, params: ApfParams) -> float:
    """Return U(x, y) (see the module docstring)."""
    value = x_m * x_m + params.alignment_a * y_m * y_m
    for obstacle in world.obstacles:
        rho, _, _ = distance_to_semicircle(x_m, y_m, obstacle)
        value += repulsion_potential(rho, params.obstacle_gain, params.obstacle_influence_m)[0]
    for box in dock_boxes(world):
        rho, _, _ = distance_to_box(x_m, y_m, box)
        value += repulsion_potential(rho, params.obstacle_gain, params.obstacle_influence_m)[0]
    if world.pool.inflation_m > 0:
        for nx, ny, offset in _wall_terms(world.pool):
            rho = nx * x_m + ny * y_m - offset
            value += repulsion_potential(rho, params.wall_gain, world.pool.inflation_m)[0]
    return value


def apf_gradient(x_m: float, y_m: float, world: WorldConfig, params: ApfParams
                 ) -> tuple[float, float]:
    """Return (dU/dx, dU/dy) at (x, y)."""
    # grad (x^2 + A y^2) = (2x, 2Ay).
    gx, gy = 2.0 * x_m, 2.0 * params.alignment_a * y_m
    for obstacle in world.obstacles:
        rho, ux, uy = distance_to_semicircle(x_m, y_m, obstacle)
        _, slope = repulsion_potential(rho, params.obstacle_gain, params.obstacle_influence_m)
        gx, gy = gx + slope * ux, gy + slope * uy
    for box in dock_boxes(world):
        rho, ux, uy = distance_to_box(x_m, y_m, box)
        _, slope = repulsion_potential(rho, params.obstacle_gain, params.obstacle_influence_m)
        gx, gy = gx + slope * ux, gy + slope * uy
    if world.pool.inflation_m > 0:
        for nx, ny, offset in _wall_terms(world.pool):
            rho = nx * x_m + ny * y_m - offset
            _, slope = repulsion_potential(rho, params.wall_gain, world.pool.inflation_m)
            gx, gy = gx + slope * nx, gy + slope * ny
    return gx, gy


class ApfPlanner:
    """Gradient descent on the thesis's potential field, from a start to the dock.

    Args:
        world: pool walls (inflated) and the semicircular virtual obstacles.
        params: field shape and descent settings.
    """

    name = "apf"

    def __init__(self, world: WorldConfig, params: ApfParams | None = None) -> None:
        self.world = world
        self.params = params or ApfParams()

    def plan(self, start_x_m: float, start_y_m: float, start_heading_rad: float = math.pi
             ) -> Path:
        """Return the descent path from (x, y) to the docked pose (0, 0, pi).

        The start heading does not shape a potential-field path; the controller turns
        the boat onto it.

        Args:
            start_x_m, start_y_m: start in map, m.
            start_heading_rad: unused by this planner (kept for the Planner protocol).

        Raises:
            PlanningError: if the start is outside the pool or inside an obstacle.
            PlanningFailedError: if the descent stalls (a local minimum) or runs too long.
        """
        del start_heading_rad
        p, world = self.params, self.world
        if not world.pool.contains(start_x_m, start_y_m):
            raise PlanningError(f"start ({start_x_m:.2f}, {start_y_m:.2f}) is outside the pool")
        for box in dock_boxes(world):
            if distance_to_box(start_x_m, start_y_m, box)[0] <= 0:
                raise PlanningError(f"start ({start_x_m:.2f}, {start_y_m:.2f}) is on the dock")
        for obstacle in world.obstacles:
            if distance_to_semicircle(start_x_m, start_y_m, obstacle)[0] <= 0:
                raise PlanningError(f"start ({start_x_m:.2f}, {start_y_m:.2f}) is inside the "
                                    f"virtual obstacle at ({obstacle.centre_x_m:g}, "
                                    f"{obstacle.centre_y_m:g})")
        goal_x, goal_y, _ = DOCK_POSE
        points = [(start_x_m, start_y_m)]
        x, y = start_x_m, start_y_m
        max_steps = int(p.max_length_m / p.step_m)
        for count in range(1, max_steps + 1):
            if math.hypot(x - goal_x, y - goal_y) <= p.goal_tolerance_m:
                return self._publish(points)
            gx, gy = apf_gradient(x, y, world, p)
            norm = math.hypot(gx, gy)
            if norm < 1e-9:
                raise self._stalled(x, y, count, "the gradient vanishes")
            # Fixed-length steps: the field sets the direction, not the speed of descent.
            x, y = x - p.step_m * gx / norm, y - p.step_m * gy / norm
            points.append((x, y))
            if count >= p.stall_window_steps:
                ox, oy = points[-1 - p.stall_window_steps]
                if math.hypot(x - ox, y - oy) < p.stall_progress_m:
                    raise self._stalled(x, y, count, "no progress (descent oscillates in place)")
        raise PlanningFailedError(
            f"APF planner gave up after {p.max_length_m:g} m of path at ({x:.3f}, {y:.3f}) "
            f"without reaching the dock")

    def _stalled(self, x_m: float, y_m: float, steps: int, why: str) -> PlanningFailedError:
        """Return the local-minimum error for a stall at (x, y)."""
        return PlanningFailedError(
            f"APF planner stuck in a local minimum at ({x_m:.3f}, {y_m:.3f}), "
            f"{math.hypot(x_m, y_m):.2f} m from the dock, after {steps} steps: {why}; "
            "try another start or another planner")

    def _publish(self, points: list[tuple[float, float]]) -> Path:
        """Return the descent points as a resampled Path that ends exactly at the dock."""
        xy = np.array(points, dtype=float)
        goal_x, goal_y, goal_heading = DOCK_POSE
        xy[-1] = (goal_x, goal_y)
        # Drop samples that collapsed onto one another before computing tangents.
        keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-9])
        xy = xy[keep]
        if len(xy) < 2:
            xy = np.array([[goal_x + 2 * self.params.step_m, goal_y], [goal_x, goal_y]])
        return smoothed_path(xy, self.params.output_spacing_m, self.params.smoothing_m,
                             goal_heading)


def smoothed_path(xy: FloatArray, spacing_m: float, smoothing_m: float,
                  goal_heading_rad: float) -> Path:
    """Resample a polyline evenly, smooth it over `smoothing_m` and give it tangent headings.

    Both end points stay where they are; the last heading is `goal_heading_rad` (the
    docked heading), since a tangent at the very end is only a one-sided difference.

    Args:
        xy: (N, 2) polyline, m (collapsed consecutive samples are dropped).
        spacing_m: output sample spacing, m.
        smoothing_m: length of the moving-average window, m (< 3 samples: no smoothing).
        goal_heading_rad: heading at the last sample, rad.
    """
    xy = xy[np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-9])]
    uniform = Path(xy[:, 0], xy[:, 1], tangent_heading(xy)).resampled(spacing_m)
    points = np.column_stack([uniform.x_m, uniform.y_m])
    window = round(smoothing_m / spacing_m)
    if window >= 3 and len(points) > 2 * window:
        points = smooth_polyline(points, window)
    points = points[np.concatenate([[True], np.hypot(*np.diff(points, axis=0).T) > 1e-9])]
    heading = tangent_heading(points)
    heading[-1] = goal_heading_rad
    return Path(points[:, 0], points[:, 1], heading)


def smooth_polyline(xy: FloatArray, window: int) -> FloatArray:
    """Return a centred moving average of a polyline that keeps both end points fixed."""
    half = window // 2
    # Odd reflection about the end points keeps the ends in place and the end tangents.
    head = 2 * xy[0] - xy[half:0:-1]
    tail = 2 * xy[-1] - xy[-2:-half - 2:-1]
    padded = np.vstack([head, xy, tail])
    kernel = np.ones(2 * half + 1) / (2 * half + 1)
    out = np.column_stack([np.convolve(padded[:, k], kernel, mode="valid") for k in range(2)])
    out[0], out[-1] = xy[0], xy[-1]
    return out


def tangent_heading(xy: FloatArray) -> FloatArray:
    """Return the tangent direction (rad) at each point of a polyline (central differences)."""
    dx = np.gradient(xy[:, 0])
    dy = np.gradient(xy[:, 1])
    return np.arctan2(dy, dx)
