"""The command path of `berth live`: the geofence, the docking controller -> thrust, and
the watchdog's neutral sequence.

A command is sent only under `runner.command_lock`, the lock the watchdog's trip takes,
so none can follow a neutral.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from tags.types import StateEstimate
from tools.live.config import LiveMode, ThrustMode
from tools.live.outputs import neutral_channels, thrust_channels

if TYPE_CHECKING:
    from tools.live.runner import LiveRunner

__all__ = ["command_tick", "control", "fence"]


def fence(runner: LiveRunner, estimate: StateEstimate) -> None:
    """Flag the watchdog when the estimate leaves the pool (berth's own geofence)."""
    pool = runner.world.pool
    x, y = (float(v) for v in np.asarray(estimate.T_map_base.translation())[:2])
    margin = 0.05
    # The dock lies behind x = 0 (down to back_x), inside the pool box.
    inside = (pool.x_min_m - margin <= x <= pool.x_max_m + margin
              and pool.y_min_m - margin <= y <= pool.y_max_m + margin)
    if not inside and not runner.watchdog.fenced:
        runner.log(f"geofence: estimate ({x:.2f}, {y:.2f}) m outside the pool")
    runner.watchdog.fenced = not inside


def control(runner: LiveRunner, estimate: StateEstimate, now: int) -> bool:
    """Compute and send a command (estimator thread); True if one was sent."""
    from control.controllers import (
        DOCKING_CONTROLLERS,
        make_controller,
        make_docking_controller,
    )
    from control.simulate import is_docked
    from control.state import PlanarState
    from planning.planners import plan_path

    if not runner.link.status.armed:
        runner.command = None
        return False  # a person arms the boat; until then berth commands nothing
    state = PlanarState.from_state_estimate(estimate)
    if runner.path is None:
        runner.path = plan_path(runner.world, (state.x_m, state.y_m, state.heading_rad),
                                planner=runner.config.planner)
        runner.controller = (
            make_docking_controller(runner.config.controller, runner.boat,
                                    1.0 / runner.config.command_rate_hz)
            if runner.config.controller in DOCKING_CONTROLLERS
            else make_controller(runner.config.controller))
        runner.log(f"planned a {runner.path.length_m:.2f} m path with {runner.config.planner}")
    speed = math.hypot(state.u_mps, state.v_mps)
    velocity: tuple[float, float] | None = None
    if is_docked(state.x_m, state.y_m, state.heading_rad, speed):
        runner.docked_since_ns = runner.docked_since_ns or now
        command = neutral_channels(runner.channels)
        if runner.config.thrust is ThrustMode.GUIDED:
            velocity = (0.0, 0.0)
    else:
        runner.docked_since_ns = None
        if runner.config.controller in DOCKING_CONTROLLERS:
            # Health-gated and stepped on the estimate's own clock, as in dock-mc.
            force, torque = runner.controller.command(estimate, runner.path, now * 1e-9)
        else:
            force, torque = runner.controller.compute(state, runner.path)
        if runner.config.thrust is ThrustMode.GUIDED:
            # Outer loop: (F, T) -> a speed and yaw-rate request for ArduPilot's loops.
            speed_mps = math.copysign(math.sqrt(abs(force) / runner.boat.drag[0]), force)
            velocity = (speed_mps, torque / 0.2)
        command, _ = thrust_channels(force, torque, runner.boat, runner.channels)
    with runner.command_lock:
        # Re-checked under the lock the watchdog's trip takes: no command after a neutral.
        if not runner.allowed:
            return False
        if velocity is not None:
            runner.link.velocity_target(velocity[0], velocity[1], now)
            runner.command = None
        else:
            runner.command = command
            runner.link.rc_override(command)
        runner.counts["commands_sent"] += 1
    return True


def command_tick(runner: LiveRunner, now: int, every: Any) -> None:
    """Run the watchdog and its neutral sequence, or refresh the last command (I/O loop)."""
    if runner.config.mode is LiveMode.ESTIMATE_ONLY:
        return
    ok = runner.watchdog.update(now)
    with runner.command_lock:
        tripped = runner.allowed and not ok
        runner.allowed = ok and runner.config.mode is LiveMode.DOCK
        if not ok or runner.config.mode is LiveMode.HOLD:
            phase = runner.watchdog.neutral_phase(now) if not ok else "neutral"
            runner.command = None
            if phase == "neutral" and (tripped or every("neutral", 0.05, now)):
                # GUIDED ignores RC overrides: HOLD is its neutral (a lapsed target
                # would loiter instead).
                if (runner.config.thrust is ThrustMode.GUIDED and not ok
                        and runner.link.status.armed and runner.link.status.mode != "HOLD"
                        and (tripped or every("hold", 0.5, now))):
                    runner.link.set_mode("HOLD")
                    runner.berth_hold = True
                runner.link.rc_override(neutral_channels(runner.channels))
                runner.counts["neutral_sent"] += 1
            elif phase == "release" and every("release", 1.0, now):
                runner.link.rc_override(neutral_channels(runner.channels, release=True))
            return
        # Refresh the last command between frames at 25 Hz: RC_OVERRIDE_TIME (0.15 s)
        # must lapse only when the companion is gone.
        if runner.command is not None and every("refresh", 0.04, now):
            runner.link.rc_override(runner.command)

