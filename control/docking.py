"""One docking run end to end: plan a path from the start, build the controller, simulate."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from control.boat import BoatConfig
from control.controllers import make_controller
from control.simulate import SimMetrics, SimResult, compute_metrics, simulate_closed_loop
from planning.path import Path
from planning.planners import plan_path
from planning.world import WorldConfig

__all__ = ["DockingRun", "run_docking", "wind_current"]


@dataclass(frozen=True)
class DockingRun:
    """What `run_docking` produced.

    Attributes:
        path: the planned path (base_link, map).
        result: the simulated run.
        metrics: its summary.
        controller: the controller's registry name.
        gains: the gains the controller used.
    """

    path: Path
    result: SimResult
    metrics: SimMetrics
    controller: str
    gains: tuple[float, ...]


def run_docking(world: WorldConfig, boat: BoatConfig,
                start_xy_heading: tuple[float, float, float],
                controller: str = "path-following", gains: Sequence[float] | None = None,
                planner: str = "apf", current_mps: tuple[float, float] = (0.0, 0.0),
                duration_s: float = 60.0, controller_rate_hz: float | None = None,
                simulation_force: bool = False, ideal_actuators: bool = False,
                seed: int | None = None) -> DockingRun:
    """Plan from the start to the dock and simulate the boat following the plan.

    Args:
        world: pool, dock and obstacles.
        boat: the boat.
        start_xy_heading: base_link start (x m, y m, heading rad).
        controller: registry name ("path-following" or "forward-angle").
        gains: controller gains, or None for its defaults.
        planner: planner registry name.
        current_mps: water current (wind drift) in map, m/s.
        duration_s: longest run, s.
        controller_rate_hz: controller rate, Hz (None: every integration step).
        simulation_force: use the thesis's simulation force law 0.75 / (1 + dist).
        ideal_actuators: bypass motors and saturation.
        seed: seed of the thrust noise (None: no noise).

    Raises:
        PlanningError, PlanningFailedError: when no path can be planned.
        ControlError: bad controller name or gains.
    """
    path = plan_path(world, start_xy_heading, planner=planner)
    chosen = make_controller(controller, gains, simulation_force=simulation_force)
    rng = None if seed is None else np.random.default_rng(seed)
    result = simulate_closed_loop(boat, path, chosen, start_xy_heading, duration_s,
                                  current_mps=current_mps, rng=rng,
                                  controller_rate_hz=controller_rate_hz,
                                  ideal_actuators=ideal_actuators)
    used = tuple(float(g) for g in getattr(chosen, "gains", gains or ()))
    return DockingRun(path, result, compute_metrics(result), controller, used)


def wind_current(speed_mps: float, direction_deg: float) -> tuple[float, float]:
    """Return the map current (x, y) of a drift `speed_mps` toward `direction_deg` (CCW from +x)."""
    angle = math.radians(direction_deg)
    return speed_mps * math.cos(angle), speed_mps * math.sin(angle)
