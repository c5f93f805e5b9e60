"""Throttle <-> thrust of the boat's two brushed motors (thesis "Thrust Testing", Figure 11).

The plant side (`throttle_to_thrust_n`) reproduces what the load cell showed: no thrust
below the 25 % dead zone, a right motor that is weaker below 50 % throttle, thrust falling
with the square of the sagging battery voltage, and a weaker reverse. The command side
(`thrust_to_throttle`) is the dead-zone compensation the controller applies: it inverts the
same curve at an assumed voltage, so a small nonzero thrust request still turns the motor.
"""

from __future__ import annotations

import math
from enum import Enum

from control.boat import MotorModel
from control.errors import ControlError

__all__ = [
    "MotorSide",
    "battery_voltage_v",
    "max_thrust_n",
    "throttle_to_thrust_n",
    "thrust_to_throttle",
]


class MotorSide(Enum):
    """Which thruster."""

    LEFT = "left"
    RIGHT = "right"


def battery_voltage_v(motor: MotorModel, elapsed_s: float) -> float:
    """Return the battery voltage after `elapsed_s` of running (linear sag, never < 0).

    Args:
        motor: the motor model.
        elapsed_s: time since the battery was at `nominal_voltage_v`, s.
    """
    return max(0.0, motor.nominal_voltage_v - motor.sag_v_per_min * elapsed_s / 60.0)


def _shape(motor: MotorModel, side: MotorSide, magnitude: float) -> float:
    """Return the normalised thrust curve (1 = left motor at full throttle) at |throttle|."""
    dz = motor.dead_zone
    if magnitude <= dz:
        return 0.0
    span = 1.0 - dz
    if side is MotorSide.LEFT:
        return motor.left_gain * (magnitude - dz) / span
    # Right motor: slope right_gain_low up to low_throttle, then right_gain (continuous).
    low = min(magnitude, motor.low_throttle)
    high = max(0.0, magnitude - motor.low_throttle)
    return (motor.right_gain_low * (low - dz) + motor.right_gain * high) / span


def throttle_to_thrust_n(motor: MotorModel, side: MotorSide, throttle: float,
                         voltage_v: float | None = None) -> float:
    """Return the thrust one motor produces at a throttle.

    Args:
        motor: the motor model.
        side: which motor.
        throttle: command in [-1, 1] (fraction of full; values outside are clipped).
        voltage_v: battery voltage, V (default nominal).

    Returns:
        Thrust along body +x, N (negative in reverse).
    """
    voltage = motor.nominal_voltage_v if voltage_v is None else voltage_v
    magnitude = min(1.0, abs(throttle))
    # Brushed DC motor with a fixed-pitch prop: thrust ~ speed^2 ~ (V / V0)^2.
    scale = motor.max_thrust_n * (voltage / motor.nominal_voltage_v) ** 2
    thrust = scale * _shape(motor, side, magnitude)
    return thrust if throttle >= 0 else -motor.reverse_fraction * thrust


def max_thrust_n(motor: MotorModel, side: MotorSide, voltage_v: float | None = None
                 ) -> tuple[float, float]:
    """Return (most negative, most positive) thrust of one motor, N."""
    forward = throttle_to_thrust_n(motor, side, 1.0, voltage_v)
    return -motor.reverse_fraction * forward, forward


def thrust_to_throttle(motor: MotorModel, side: MotorSide, thrust_n: float,
                       voltage_v: float | None = None) -> float:
    """Return the throttle that produces `thrust_n` (dead-zone compensation).

    Exactly zero thrust maps to zero throttle; any other request maps to a throttle
    beyond the dead zone. Requests beyond the motor's range saturate at +-1.

    Args:
        motor: the motor model.
        side: which motor.
        thrust_n: wanted thrust along body +x, N.
        voltage_v: the voltage the command side assumes, V (default nominal).

    Returns:
        Throttle in [-1, 1].

    Raises:
        ControlError: if the thrust is not finite or the voltage is not positive.
    """
    voltage = motor.nominal_voltage_v if voltage_v is None else voltage_v
    if not math.isfinite(thrust_n) or voltage <= 0:
        raise ControlError(f"cannot invert thrust {thrust_n} N at {voltage} V")
    if thrust_n == 0.0:
        return 0.0
    scale = motor.max_thrust_n * (voltage / motor.nominal_voltage_v) ** 2
    wanted = abs(thrust_n) / scale
    if thrust_n < 0:
        wanted /= motor.reverse_fraction
    dz, span = motor.dead_zone, 1.0 - motor.dead_zone
    if side is MotorSide.LEFT:
        magnitude = dz + wanted * span / motor.left_gain
    else:
        knee = motor.right_gain_low * (motor.low_throttle - dz) / span
        if wanted <= knee:
            magnitude = dz + wanted * span / motor.right_gain_low
        else:
            magnitude = motor.low_throttle + (wanted - knee) * span / motor.right_gain
    magnitude = min(1.0, magnitude)
    return magnitude if thrust_n > 0 else -magnitude
