"""Closed-loop docking simulation: controller -> allocation -> motors -> 3-DOF model.

Used by `berth dock-sim`, by tools/sim's sensor simulator (it reads the full state and
accelerations at every step) and by tools/bench/table4.py.

Signal chain per controller tick (zero-order hold between ticks):
    base_link PlanarState -> controller (F, T) -> allocate_thrust, limited to each motor's
    range at nominal voltage -> thrust_to_throttle (dead-zone compensation, nominal
    voltage) -> throttle_to_thrust_n at the *sagging* battery voltage (the plant) ->
    thrusts_to_wrench -> RK4 of the cg model with the water current -> (optional) hull-wall
    contact (`control.contact`: inelastic, with friction; untouched when clear of walls).
With `ideal_actuators=True` the controller's (F, T) is applied directly (no dead zone, no
saturation, no sag), which is what the thesis's MATLAB simulations appear to have done.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from control.boat import BoatConfig
from control.contact import Walls, resolve_wall_contact
from control.controllers import Controller
from control.dynamics import (
    allocate_thrust,
    base_to_cg,
    cg_to_base,
    derivatives,
    step,
    thrusts_to_wrench,
)
from control.errors import ControlError
from control.motor import (
    MotorSide,
    battery_voltage_v,
    max_thrust_n,
    throttle_to_thrust_n,
    thrust_to_throttle,
)
from control.state import PlanarState
from planning.path import Path
from tags.frames import wrap_angle
from tags.types import FloatArray

__all__ = [
    "DOCK_HEADING_TOL_DEG",
    "DOCK_POSITION_TOL_M",
    "DOCK_SPEED_TOL_MPS",
    "SimMetrics",
    "SimResult",
    "compute_metrics",
    "is_docked",
    "simulate_closed_loop",
]

DOCK_POSITION_TOL_M = 0.05
"""Docked: base_link within this distance of (0, 0), m."""
DOCK_HEADING_TOL_DEG = 10.0
"""Docked: heading within this of pi, deg."""
DOCK_SPEED_TOL_MPS = 0.05
"""Docked: ground speed below this, m/s."""
THRUST_NOISE_FRACTION = 0.03
"""Per-motor multiplicative thrust noise (1 sigma) when an rng is given."""


@dataclass(frozen=True)
class SimResult:
    """The simulated run, one row per integration step (arrays of equal length).

    Attributes:
        t_s: time, s.
        x_m, y_m, psi_rad: base_link pose in map (heading wrapped to [-pi, pi)).
        u_mps, v_mps, r_radps: base_link velocity over ground in base_link (FLU).
        du_mps2, dv_mps2, dr_radps2: time derivatives of u, v, r (body-frame components;
            the inertial acceleration in base_link is (du - r v, dv + r u)).
        thrust_left_n, thrust_right_n: thrust the motors produced, N.
        throttle_left, throttle_right: throttle commands in [-1, 1] (0 if ideal).
        force_cmd_n, torque_cmd_nm: the controller's (F, T) request.
        cross_track_m: distance from base_link to the path, m.
        path_s_m: arc length of the closest path point, m (the path's length once the
            boat has reached or passed its end).
        path_length_m: length of the path followed, m.
        wall_contact: per row, whether the hull hit a wall in the step that ended there.
        docked: whether the docked condition was met.
        docked_at_s: first time it was met, s (NaN if never).
    """

    t_s: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    psi_rad: FloatArray
    u_mps: FloatArray
    v_mps: FloatArray
    r_radps: FloatArray
    du_mps2: FloatArray
    dv_mps2: FloatArray
    dr_radps2: FloatArray
    thrust_left_n: FloatArray
    thrust_right_n: FloatArray
    throttle_left: FloatArray
    throttle_right: FloatArray
    force_cmd_n: FloatArray
    torque_cmd_nm: FloatArray
    cross_track_m: FloatArray
    path_s_m: FloatArray
    wall_contact: npt.NDArray[np.bool_]
    path_length_m: float
    docked: bool
    docked_at_s: float

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True)
class SimMetrics:
    """Summary of a run (the keys of dock-sim's metrics.json)."""

    cross_track_rmse_m: float
    cross_track_max_m: float
    final_position_error_m: float
    final_heading_error_deg: float
    docked: bool
    duration_s: float

    def to_dict(self) -> dict[str, float | bool]:
        """Return the metrics as a JSON-ready mapping."""
        return asdict(self)

_COLUMNS = ("t_s", "x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps", "du_mps2", "dv_mps2",
            "dr_radps2", "thrust_left_n", "thrust_right_n", "throttle_left", "throttle_right",
            "force_cmd_n", "torque_cmd_nm", "cross_track_m", "path_s_m")


def is_docked(x_m: float, y_m: float, heading_rad: float, speed_mps: float) -> bool:
    """Return True if base_link is at (0, 0, pi) within tolerance and slow."""
    heading_error = abs(float(wrap_angle(heading_rad - math.pi)))
    return (math.hypot(x_m, y_m) <= DOCK_POSITION_TOL_M
            and math.degrees(heading_error) <= DOCK_HEADING_TOL_DEG
            and speed_mps <= DOCK_SPEED_TOL_MPS)


def simulate_closed_loop(boat: BoatConfig, path: Path, controller: Controller,
                         start_xy_psi: tuple[float, float, float], duration_s: float,
                         dt_s: float = 0.005,
                         current_mps: tuple[float, float] = (0.0, 0.0),
                         rng: np.random.Generator | None = None,
                         controller_rate_hz: float | None = None,
                         stop_when_docked: bool = True,
                         ideal_actuators: bool = False,
                         walls: Walls | None = None) -> SimResult:
    """Simulate the boat docking along `path` under `controller`.

    Args:
        boat: the boat (dynamics and motors).
        path: the path handed to the controller.
        controller: any `Controller`.
        start_xy_psi: base_link start pose (x m, y m, heading rad), at rest.
        duration_s: longest run, s.
        dt_s: integration step, s.
        current_mps: water current (wind drift) in map, m/s.
        rng: if given, adds THRUST_NOISE_FRACTION multiplicative thrust noise per motor.
        controller_rate_hz: controller update rate (e.g. 5 Hz like the boat's
            localization); None runs it every step.
        stop_when_docked: end the run at the first docked step.
        ideal_actuators: apply (F, T) directly, bypassing allocation and motors.
        walls: if given, the hull (boat.yaml length x beam) stops at them
            (`control.contact.resolve_wall_contact` after every step); None: open water,
            as the thesis's simulations had.

    Returns:
        The per-step SimResult.

    Raises:
        ControlError: non-positive duration, step or controller rate.
    """
    if not (duration_s > 0 and dt_s > 0 and math.isfinite(duration_s)):
        raise ControlError(f"need duration > 0 and dt > 0, got {duration_s} s, {dt_s} s")
    if controller_rate_hz is not None and not controller_rate_hz > 0:
        raise ControlError(f"controller rate must be > 0 Hz, got {controller_rate_hz}")
    hold_steps = 1 if controller_rate_hz is None else max(
        1, round(1.0 / (controller_rate_hz * dt_s)))
    steps = math.ceil(duration_s / dt_s) + 1
    rows = np.full((steps, len(_COLUMNS)), np.nan)
    motor = boat.motor
    left_limits = max_thrust_n(motor, MotorSide.LEFT)
    right_limits = max_thrust_n(motor, MotorSide.RIGHT)
    ox, oy = float(boat.cg_offset_m[0]), float(boat.cg_offset_m[1])
    x0, y0, psi0 = start_xy_psi
    state_cg = base_to_cg(np.array([x0, y0, psi0, 0.0, 0.0, 0.0]), boat)
    force = torque = 0.0
    throttles = (0.0, 0.0)
    docked_at = math.nan
    count = steps
    contact = np.zeros(steps, dtype=bool)
    for k in range(steps):
        t = k * dt_s
        base = cg_to_base(state_cg, boat)
        if k % hold_steps == 0:
            force, torque = controller.compute(PlanarState.from_array(base), path)
            if not (math.isfinite(force) and math.isfinite(torque)):
                raise ControlError(f"controller {controller.name} returned F={force}, "
                                   f"T={torque} at t={t:.3f} s")
            if not ideal_actuators:
                left_cmd, right_cmd = allocate_thrust(force, torque, boat, left_limits,
                                                      right_limits)
                throttles = (thrust_to_throttle(motor, MotorSide.LEFT, left_cmd),
                             thrust_to_throttle(motor, MotorSide.RIGHT, right_cmd))
        if ideal_actuators:
            wrench = np.array([force, 0.0, torque])
            d_sep = boat.thruster_separation_m
            left, right = 0.5 * force - torque / d_sep, 0.5 * force + torque / d_sep
        else:
            voltage = battery_voltage_v(motor, t)
            left = throttle_to_thrust_n(motor, MotorSide.LEFT, throttles[0], voltage)
            right = throttle_to_thrust_n(motor, MotorSide.RIGHT, throttles[1], voltage)
            if rng is not None:
                left *= 1.0 + THRUST_NOISE_FRACTION * float(rng.standard_normal())
                right *= 1.0 + THRUST_NOISE_FRACTION * float(rng.standard_normal())
            wrench = thrusts_to_wrench(left, right, boat)
        d_cg = derivatives(state_cg, wrench, boat, current_mps)
        # base_link body velocity is (u + r oy, v - r ox): differentiate it.
        du, dv, dr = d_cg[3] + d_cg[5] * oy, d_cg[4] - d_cg[5] * ox, d_cg[5]
        closest = path.closest_point(float(base[0]), float(base[1]))
        rows[k] = [t, base[0], base[1], wrap_angle(float(base[2])), base[3], base[4],
                   base[5], du, dv, dr, left, right, throttles[0], throttles[1], force,
                   torque, closest.distance_m, closest.s_m]
        speed = math.hypot(float(base[3]), float(base[4]))
        if math.isnan(docked_at) and is_docked(float(base[0]), float(base[1]),
                                               float(base[2]), speed):
            docked_at = t
            if stop_when_docked:
                count = k + 1
                break
        state_cg = step(state_cg, wrench, boat, dt_s, current_mps)
        if walls is not None:
            state_cg, touched = resolve_wall_contact(state_cg, boat, walls)
            if touched and k + 1 < steps:
                contact[k + 1] = True
    data = rows[:count]
    columns = {name: np.ascontiguousarray(data[:, i]) for i, name in enumerate(_COLUMNS)}
    return SimResult(**columns, wall_contact=contact[:count], path_length_m=path.length_m,
                     docked=not math.isnan(docked_at), docked_at_s=docked_at)


def compute_metrics(result: SimResult, on_path_only: bool = False) -> SimMetrics:
    """Return the run's cross-track statistics and final errors against (0, 0, pi).

    Args:
        result: a simulated run.
        on_path_only: take the cross-track statistics only over the samples before the
            boat first reaches the end of the path (what "path error" means while
            following; afterwards the boat is station keeping, not path following).
    """
    cross = result.cross_track_m
    if on_path_only:
        reached = np.flatnonzero(result.path_s_m >= result.path_length_m - 1e-9)
        end = int(reached[0]) + 1 if len(reached) else len(cross)
        cross = cross[:end]
    heading_error = abs(float(wrap_angle(float(result.psi_rad[-1]) - math.pi)))
    return SimMetrics(
        cross_track_rmse_m=float(np.sqrt(np.mean(cross * cross))),
        cross_track_max_m=float(np.max(cross)),
        final_position_error_m=float(math.hypot(result.x_m[-1], result.y_m[-1])),
        final_heading_error_deg=math.degrees(heading_error),
        docked=result.docked,
        duration_s=float(result.t_s[-1]),
    )


def planar_states(result: SimResult) -> list[PlanarState]:
    """Return the run's base_link states as PlanarState records."""
    return [PlanarState(float(result.x_m[i]), float(result.y_m[i]), float(result.psi_rad[i]),
                        float(result.u_mps[i]), float(result.v_mps[i]),
                        float(result.r_radps[i])) for i in range(len(result))]
