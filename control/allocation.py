"""Thrust allocation for the controller side: (F, T) -> throttles through the motor inverse.

`control.dynamics.allocate_thrust` gives torque priority, which is right while the boat
is under way but wrong for a turn on the spot: the reverse thrust is weaker (boat.yaml
`reverse_fraction`), so a torque beyond what the pair makes with zero net force is bought
with forward surge and the boat creeps into the wall it is turning away from. Here the
torque is first clipped to what the motors make *at the requested force's sign-neutral
point* (net force zero), then `allocate_thrust` keeps it and moves the common part, and
`control.motor.thrust_to_throttle` inverts the motor curve (dead zone, weak right motor)
at the voltage the controller assumes.
"""

from __future__ import annotations

from dataclasses import dataclass

from control.boat import BoatConfig
from control.dynamics import allocate_thrust
from control.motor import MotorSide, max_thrust_n, thrust_to_throttle

__all__ = ["Allocation", "allocate"]


@dataclass(frozen=True)
class Allocation:
    """One allocation: per-motor thrust wanted, the throttles, and whether it saturated."""

    left_n: float
    right_n: float
    throttle_left: float
    throttle_right: float
    saturated: bool


def allocate(force_n: float, torque_nm: float, boat: BoatConfig,
             voltage_v: float | None = None) -> Allocation:
    """Return the throttles that best produce (F, T) with the boat's motors.

    Args:
        force_n: surge force wanted, N.
        torque_nm: CCW yaw torque wanted, N m.
        boat: motors and thruster separation.
        voltage_v: battery voltage the command side assumes, V (default nominal).
    """
    motor = boat.motor
    left_lim = max_thrust_n(motor, MotorSide.LEFT, voltage_v)
    right_lim = max_thrust_n(motor, MotorSide.RIGHT, voltage_v)
    d_sep = boat.thruster_separation_m
    # Largest half difference with a zero common part: each motor's weaker direction.
    ccw_max = min(right_lim[1], -left_lim[0])
    cw_max = min(-right_lim[0], left_lim[1])
    half = torque_nm / d_sep
    clipped = min(ccw_max, max(-cw_max, half))
    left, right = allocate_thrust(force_n, clipped * d_sep, boat, left_lim, right_lim)
    saturated = (clipped != half
                 or abs((left + right) - force_n) > 1e-9
                 or abs(0.5 * (right - left) * d_sep - torque_nm) > 1e-9)
    return Allocation(left, right, thrust_to_throttle(motor, MotorSide.LEFT, left, voltage_v),
                      thrust_to_throttle(motor, MotorSide.RIGHT, right, voltage_v), saturated)
