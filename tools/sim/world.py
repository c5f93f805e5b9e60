"""World simulation: the scenario's path, controller and disturbances through the 3-DOF model.

The planar truth comes from `control.simulate.simulate_closed_loop` (the thesis's boat
model with its motors, dead zone and battery sag). What this module adds is the *world*:
where the boat starts (seeded, anywhere the APF planner can reach the dock from *and* the
controller docks from: see below), the
water current / wind drift the thesis saw (up to 0.2 m/s with the thrusters off; we
default to a few cm/s), and a seeded extra mismatch of the right motor on top of
boat.yaml's nominal asymmetry (the thesis's "commonly observed initial rotation"), and
the walls: the hull stops at the pool walls and the dock (`control.contact`) instead of
sailing through them.

Docking starts: with the thesis's default gains only about a quarter of uniformly drawn
plannable starts docked (the path-following law saturates the motors on tight APF
turns and the boat ends on a wall). A benchmark run that never docks measures the
controller's failure, not the estimator, so each plannable draw is screened by a trial
run (the same true boat, current and walls, no thrust noise, a 10 ms step) and redrawn
from the same seeded generator until one docks, at most `MAX_DOCKING_TRIALS` times
(then the last is kept). The draw is still a function of the seed alone; a seed whose
first plannable start docks (seed 1, the embedded dataset's) keeps it. Over seeds 0-19,
13 docked before the screen (with walls) and 20 after.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from control.boat import BoatConfig
from control.contact import walls_from_world
from control.controllers import make_controller
from control.simulate import SimResult, simulate_closed_loop
from control.state import PlanarState
from planning.errors import PlanningError
from planning.path import Path, circle_path, straight_path
from planning.planners import plan_path
from planning.world import WorldConfig
from tools.errors import ToolError
from tools.sim.config import Scenario, SimConfig, Subsystem

__all__ = ["CIRCLE_WRENCH", "TABLE3_K2_K3", "ConstantWrench", "PlanarRun", "simulate_world"]

TABLE3_K2_K3 = (2.0, 0.1)
"""K2, K3 of the thesis's straight-line runs (Figure 20: K1 = 5, K2 = 2, K3 = 0.1)."""

CIRCLE_WRENCH = (0.4, 0.1)
"""(F N, T N m) of the circular step input: through the motors (dead zone, mismatch),
a circle of about 0.45 m radius at 0.2 m/s, inside the pool."""

CIRCLE_RADIUS_M = 0.45
"""Radius of the nominal circle the step input traces (for the cross-track figure)."""

STRAIGHT_START_OFFSET = (0.2, -0.5)
"""Default straight-run start relative to the line: (lateral m, heading rad)."""

_START_MARGIN_M = 0.4
_MAX_START_DRAWS = 200

MAX_DOCKING_TRIALS = 8
"""Plannable docking starts tried before one that the trial run does not dock is kept."""
TRIAL_DURATION_S = 40.0
"""Length of the trial run that screens a docking start, s."""
TRIAL_DT_S = 0.01
"""Integration step of the trial run, s (twice the run's: a screen, not the truth)."""


@dataclass(frozen=True)
class ConstantWrench:
    """An open-loop 'controller' that applies a fixed surge force and yaw torque (step input).

    Attributes:
        force_n: surge force, N.
        torque_nm: CCW yaw torque, N m.
    """

    force_n: float
    torque_nm: float
    name: str = "step-input"

    def compute(self, state: PlanarState, path: Path) -> tuple[float, float]:
        """Return the constant (F N, T N m), whatever the state."""
        del state, path
        return self.force_n, self.torque_nm


@dataclass(frozen=True)
class PlanarRun:
    """The planar truth of a run and how it was set up.

    Attributes:
        result: the per-step simulation (base_link pose and body rates in map).
        path: the path the controller followed (the nominal circle for open loop).
        start_xy_heading: start pose (x m, y m, heading rad).
        gains: controller gains (K1, K2, K3), or () for the open-loop circle.
        current_mps: the water current, map (x, y), m/s.
        boat: the *true* boat simulated (with the drawn motor mismatch).
    """

    result: SimResult
    path: Path
    start_xy_heading: tuple[float, float, float]
    gains: tuple[float, ...]
    current_mps: tuple[float, float]
    boat: BoatConfig


def _random_docking_start(world: WorldConfig, rng: np.random.Generator,
                          docks: Callable[[tuple[float, float, float], Path], bool] | None = None,
                          ) -> tuple[tuple[float, float, float], Path]:
    """Draw starts over the pool until the APF planner reaches the dock from one.

    Args:
        world: pool and planner obstacles.
        rng: the start generator (the only one drawn from, so the result is per seed).
        docks: if given, also require that a trial simulation from the start docks; after
            `MAX_DOCKING_TRIALS` plannable starts that fail it, the last is kept anyway
            (a seed always gives a run, only not always a docked one).

    Raises:
        ToolError: if no start among `_MAX_START_DRAWS` draws can be planned from.
    """
    pool = world.pool
    last_error: Exception | None = None
    fallback: tuple[tuple[float, float, float], Path] | None = None
    trials = 0
    for _ in range(_MAX_START_DRAWS):
        x = float(rng.uniform(0.6, pool.x_max_m - _START_MARGIN_M))
        y = float(rng.uniform(pool.y_min_m + _START_MARGIN_M, pool.y_max_m - _START_MARGIN_M))
        heading = float(rng.uniform(-math.pi, math.pi))
        try:
            path = plan_path(world, (x, y, heading))
        except PlanningError as exc:  # a local minimum or a start inside an obstacle
            last_error = exc
            continue
        if docks is None or docks((x, y, heading), path):
            return (x, y, heading), path
        fallback = ((x, y, heading), path)
        trials += 1
        if trials >= MAX_DOCKING_TRIALS:
            return fallback
    if fallback is not None:
        return fallback
    raise ToolError(f"no start among {_MAX_START_DRAWS} draws reaches the dock "
                    f"(last: {last_error})")


def _straight_end(world: WorldConfig, start: tuple[float, float, float]) -> tuple[float, float]:
    """Return where a straight run from `start` along its heading meets the pool margin."""
    pool, (x, y, heading) = world.pool, start
    c, s = math.cos(heading), math.sin(heading)
    lo_x, hi_x = pool.x_min_m + _START_MARGIN_M, pool.x_max_m - _START_MARGIN_M
    lo_y, hi_y = pool.y_min_m + _START_MARGIN_M, pool.y_max_m - _START_MARGIN_M
    limits = []
    if abs(c) > 1e-9:
        limits.append(((hi_x if c > 0 else lo_x) - x) / c)
    if abs(s) > 1e-9:
        limits.append(((hi_y if s > 0 else lo_y) - y) / s)
    length = min(limits) if limits else 0.0
    if length < 0.5:
        raise ToolError(f"a straight run from ({x:.2f}, {y:.2f}) heading {heading:.2f} rad "
                        "leaves the pool within 0.5 m")
    return x + length * c, y + length * s


def _true_boat(boat: BoatConfig, mismatch_std: float, rng: np.random.Generator) -> BoatConfig:
    """Return the boat with the right motor's gains scaled by a seeded factor."""
    factor = float(np.clip(1.0 + rng.normal(0.0, mismatch_std), 0.8, 1.2))
    motor = dataclasses.replace(boat.motor, right_gain=boat.motor.right_gain * factor,
                                right_gain_low=boat.motor.right_gain_low * factor)
    return dataclasses.replace(boat, motor=motor)


def simulate_world(config: SimConfig, boat: BoatConfig, world: WorldConfig,
                   rngs: dict[Subsystem, np.random.Generator]) -> PlanarRun:
    """Run the scenario's planar simulation for the whole duration.

    The run does not stop at docking: the controller keeps the boat in the berth for the
    rest of the duration, as a recording would continue.

    Args:
        config: scenario, duration, gains, start and disturbances.
        boat: the nominal boat (boat.yaml).
        world: pool, dock and planner obstacles.
        rngs: the run's generators (`subsystem_rngs`).

    Returns:
        The planar run.

    Raises:
        ToolError: no valid start, or a start the scenario cannot use.
    """
    angle = float(rngs[Subsystem.CURRENT].uniform(-math.pi, math.pi))
    speed = float(rngs[Subsystem.CURRENT].uniform(0.0, config.current_max_mps))
    current = (speed * math.cos(angle), speed * math.sin(angle))
    true_boat = _true_boat(boat, config.motor_mismatch_std, rngs[Subsystem.MOTOR])
    gains: tuple[float, ...]
    walls = walls_from_world(world)
    if config.scenario is Scenario.DOCKING:
        controller = make_controller("path-following", config.gains)
        if config.start_xy_heading is None:
            def docks(trial_start: tuple[float, float, float], trial_path: Path) -> bool:
                # The same boat, current and walls, without the thrust noise: the draw
                # stays a function of the seed and the controller's own reach.
                trial = simulate_closed_loop(
                    true_boat, trial_path, controller, trial_start, TRIAL_DURATION_S,
                    dt_s=TRIAL_DT_S, current_mps=current,
                    controller_rate_hz=config.controller_rate_hz, walls=walls)
                return trial.docked

            start, path = _random_docking_start(world, rngs[Subsystem.START], docks)
        else:
            start = config.start_xy_heading
            try:
                path = plan_path(world, start)
            except PlanningError as exc:
                raise ToolError(f"cannot plan a docking path from {start}: {exc}") from exc
        gains = tuple(getattr(controller, name) for name in ("k1", "k2", "k3"))
    elif config.scenario is Scenario.STRAIGHT:
        pool = world.pool
        if config.start_xy_heading is None:
            # The line runs up the pool's far side; the boat starts beside it and turned
            # off it, so the heading loop is excited as in the thesis's step tests.
            line_x = pool.x_max_m - 0.6
            line_start = (line_x, pool.y_min_m + _START_MARGIN_M, 0.5 * math.pi)
            path = straight_path(line_start[:2], _straight_end(world, line_start))
            start = (line_x + STRAIGHT_START_OFFSET[0], line_start[1],
                     0.5 * math.pi + STRAIGHT_START_OFFSET[1])
        else:
            start = config.start_xy_heading
            path = straight_path(start[:2], _straight_end(world, start))
        gains = config.gains if config.gains is not None else (5.0, *TABLE3_K2_K3)
        controller = make_controller("path-following", gains)
    else:
        pool = world.pool
        centre_x = 0.5 * (0.5 + pool.x_max_m)
        start = config.start_xy_heading or (centre_x, -CIRCLE_RADIUS_M, 0.0)
        # The nominal circle: CCW from the start, centred to its left.
        path = circle_path((start[0] - CIRCLE_RADIUS_M * math.sin(start[2]),
                            start[1] + CIRCLE_RADIUS_M * math.cos(start[2])),
                           CIRCLE_RADIUS_M, start[2] - 0.5 * math.pi)
        gains = ()
        force, torque = CIRCLE_WRENCH
        controller = ConstantWrench(force, torque)
    result = simulate_closed_loop(
        true_boat, path, controller, start, config.duration_s, dt_s=0.005,
        current_mps=current, rng=rngs[Subsystem.THRUST_NOISE],
        controller_rate_hz=config.controller_rate_hz, stop_when_docked=False,
        walls=walls)
    return PlanarRun(result, path, (float(start[0]), float(start[1]), float(start[2])),
                     tuple(float(g) for g in gains), current, true_boat)
