"""System identification: the batched model is the model, and the fit recovers a boat.

Development seed only (12); the benchmark seeds live in tools/bench/sysid.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from control.boat import BoatConfig, load_boat
from control.dynamics import derivatives, derivatives_batch
from control.motor import MotorSide, battery_voltage_v, throttle_to_thrust_n
from control.shooting import motor_basis, shooting_bounds
from control.sysid import InputKind, SysidConfig, SysidLog, fit, parameters_of
from planning.world import default_dataset_dir
from tools.sysid.excitation import ExcitationConfig, simulate_excitation


@pytest.fixture(scope="module")
def boat() -> BoatConfig:
    return load_boat(default_dataset_dir() / "boat.yaml")


def test_batched_derivatives_match_the_scalar_model(boat: BoatConfig) -> None:
    rng = np.random.default_rng(3)
    states = rng.uniform(-1, 1, (50, 6)) * [3, 3, 3, 0.8, 0.3, 1.5]
    wrenches = rng.uniform(-1, 1, (50, 3)) * [3, 0, 0.25]
    currents = rng.uniform(-0.1, 0.1, (50, 2))
    batch = derivatives_batch(states, wrenches, boat.mass_kg, boat.izz_kgm2,
                              np.array(boat.drag), currents)
    for row in range(50):
        np.testing.assert_allclose(batch[row], derivatives(states[row], wrenches[row], boat,
                                                           currents[row]), atol=1e-12)


def test_motor_basis_with_the_boat_gains_is_the_motor_curve(boat: BoatConfig) -> None:
    throttle = np.linspace(-1.0, 1.0, 81)
    elapsed = np.full_like(throttle, 600.0)
    basis = motor_basis(boat.motor, throttle, throttle, elapsed)
    m = boat.motor
    sign = np.where(throttle >= 0, 1.0, -m.reverse_fraction)
    left = sign * m.left_gain * basis[:, 0]
    right = sign * (m.right_gain * basis[:, 1] + m.right_gain_low * basis[:, 2])
    voltage = battery_voltage_v(m, 600.0)
    np.testing.assert_allclose(left, [throttle_to_thrust_n(m, MotorSide.LEFT, t, voltage)
                                      for t in throttle], atol=1e-12)
    np.testing.assert_allclose(right, [throttle_to_thrust_n(m, MotorSide.RIGHT, t, voltage)
                                       for t in throttle], atol=1e-12)


def test_fit_recovers_drag_and_motor_gains_from_a_short_noisy_log(boat: BoatConfig) -> None:
    log, drift = simulate_excitation(boat, ExcitationConfig(duration_s=30.0, seed=12))
    truth = {**parameters_of(boat), **drift}
    # Start far from the answer: every parameter doubled or halved.
    start = {name: value * (2.0 if i % 2 else 0.5)
             for i, (name, value) in enumerate(parameters_of(boat).items())}
    result = fit(log, boat, SysidConfig(), initial=start)
    assert result.success
    assert result.residual_rms_m < 0.015        # the 1 cm pose noise, not a misfit
    for name, value, std in zip(result.names, result.values, result.std, strict=True):
        if name.startswith("current"):
            assert abs(value - truth[name]) < 0.01, name
            continue
        error = abs(value - truth[name]) / abs(truth[name])
        # D3, the sway coupling, is the weakly excited one (5 % 1-sigma in 30 s).
        assert error < (0.2 if name == "D3" else 0.1), (name, value, truth[name])
        assert abs(value - truth[name]) < 4.0 * std + 1e-9, (name, value, std)


def test_a_thrust_log_fits_drag_only(boat: BoatConfig) -> None:
    log, _ = simulate_excitation(boat, ExcitationConfig(duration_s=12.0, seed=4))
    m = boat.motor
    left = [throttle_to_thrust_n(m, MotorSide.LEFT, t, battery_voltage_v(m, s))
            for t, s in zip(log.left, log.command_t_s, strict=True)]
    right = [throttle_to_thrust_n(m, MotorSide.RIGHT, t, battery_voltage_v(m, s))
             for t, s in zip(log.right, log.command_t_s, strict=True)]
    thrust_log = SysidLog(log.pose_t_s, log.x_m, log.y_m, log.psi_rad, log.command_t_s,
                          np.array(left), np.array(right), kind=InputKind.THRUST)
    result = fit(thrust_log, boat, SysidConfig(segment_s=4.0))
    assert result.names == ("D1", "D2", "D3", "D4", "D5", "current_x_mps", "current_y_mps")
    assert abs(result.as_dict()["D1"] - boat.drag[0]) / boat.drag[0] < 0.1


def test_no_segment_spans_a_wall_contact_or_a_gap() -> None:
    t = np.r_[np.arange(0.0, 10.0, 0.2), np.arange(20.0, 26.0, 0.2)]
    zeros = np.zeros_like(t)
    log = SysidLog(t, zeros, zeros, zeros, t, zeros, zeros, breaks_t_s=np.array([4.1]))
    bounds, linked = shooting_bounds(log, 3.0)
    for first, last in bounds:
        assert not (t[first] < 4.1 <= t[last])
        assert not (t[first] < 15.0 < t[last])
    tied = [t[bounds[k][1]] for k in range(len(linked)) if linked[k]]
    assert all(not (4.0 <= stamp <= 4.2) and not (9.0 < stamp < 20.0) for stamp in tied)
    assert sum(last - first + 1 for first, last in bounds) >= len(t) - 3
