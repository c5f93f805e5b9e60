"""Throttle <-> thrust: dead zone, weaker right motor, battery sag, and the inverse."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.boat import BoatConfig, load_boat
from control.errors import ControlError
from control.motor import (
    MotorSide,
    battery_voltage_v,
    max_thrust_n,
    throttle_to_thrust_n,
    thrust_to_throttle,
)
from planning.world import default_dataset_dir

_MOTOR = load_boat(default_dataset_dir() / "boat.yaml").motor


@pytest.mark.parametrize("side", list(MotorSide))
def test_motors_make_no_thrust_inside_the_dead_zone(boat: BoatConfig, side: MotorSide) -> None:
    for throttle in (0.0, 0.1, 0.2, 0.249, -0.2):
        assert throttle_to_thrust_n(boat.motor, side, throttle) == 0.0
    assert throttle_to_thrust_n(boat.motor, side, 0.26) > 0.0


def test_right_motor_is_weaker_and_weakest_below_half_throttle(boat: BoatConfig) -> None:
    m = boat.motor
    for throttle in (0.3, 0.45, 0.7, 1.0):
        assert (throttle_to_thrust_n(m, MotorSide.RIGHT, throttle)
                < throttle_to_thrust_n(m, MotorSide.LEFT, throttle))
    # Slopes: below low_throttle the right motor's slope is right_gain_low / left_gain.
    low = [throttle_to_thrust_n(m, side, 0.45) - throttle_to_thrust_n(m, side, 0.35)
           for side in (MotorSide.RIGHT, MotorSide.LEFT)]
    high = [throttle_to_thrust_n(m, side, 0.9) - throttle_to_thrust_n(m, side, 0.8)
            for side in (MotorSide.RIGHT, MotorSide.LEFT)]
    assert low[0] / low[1] == pytest.approx(m.right_gain_low / m.left_gain)
    assert high[0] / high[1] == pytest.approx(m.right_gain / m.left_gain)


def test_full_left_throttle_gives_max_thrust_and_reverse_is_weaker(boat: BoatConfig) -> None:
    m = boat.motor
    assert throttle_to_thrust_n(m, MotorSide.LEFT, 1.0) == pytest.approx(m.max_thrust_n)
    assert throttle_to_thrust_n(m, MotorSide.LEFT, -1.0) == pytest.approx(
        -m.reverse_fraction * m.max_thrust_n)
    lo, hi = max_thrust_n(m, MotorSide.LEFT)
    assert (lo, hi) == pytest.approx((-m.reverse_fraction * m.max_thrust_n, m.max_thrust_n))


def test_thrust_falls_with_the_square_of_the_sagging_battery(boat: BoatConfig) -> None:
    m = boat.motor
    voltage = battery_voltage_v(m, 600.0)
    assert voltage == pytest.approx(m.nominal_voltage_v - 10 * m.sag_v_per_min)
    ratio = (throttle_to_thrust_n(m, MotorSide.LEFT, 0.8, voltage)
             / throttle_to_thrust_n(m, MotorSide.LEFT, 0.8))
    assert ratio == pytest.approx((voltage / m.nominal_voltage_v) ** 2)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(list(MotorSide)), st.floats(-1.0, 1.0), st.floats(6.0, 8.4))
def test_inverse_recovers_the_throttle_outside_the_dead_zone(side: MotorSide, throttle: float,
                                                             voltage: float) -> None:
    thrust = throttle_to_thrust_n(_MOTOR, side, throttle, voltage)
    if thrust == 0.0:
        assert abs(throttle) <= _MOTOR.dead_zone
        return
    assert thrust_to_throttle(_MOTOR, side, thrust, voltage) == pytest.approx(throttle, abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(list(MotorSide)), st.floats(-0.7, 1.2).filter(lambda f: abs(f) > 1e-6))
def test_compensated_command_produces_the_requested_thrust(side: MotorSide,
                                                           thrust: float) -> None:
    lo, hi = max_thrust_n(_MOTOR, side)
    throttle = thrust_to_throttle(_MOTOR, side, thrust)
    assert abs(throttle) > _MOTOR.dead_zone  # any nonzero request clears the dead zone
    produced = throttle_to_thrust_n(_MOTOR, side, throttle)
    assert produced == pytest.approx(float(np.clip(thrust, lo, hi)), abs=1e-9)


def test_zero_thrust_maps_to_zero_throttle_and_nan_is_refused(boat: BoatConfig) -> None:
    assert thrust_to_throttle(boat.motor, MotorSide.LEFT, 0.0) == 0.0
    with pytest.raises(ControlError):
        thrust_to_throttle(boat.motor, MotorSide.LEFT, float("nan"))
