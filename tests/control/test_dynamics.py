"""The 3-DOF model: its FLU form against the thesis's NED equations, steady states, allocation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.boat import BoatConfig, load_boat
from control.dynamics import (
    allocate_thrust,
    base_to_cg,
    cg_to_base,
    derivatives,
    steady_forward_speed_mps,
    step,
    thrusts_to_wrench,
)
from control.errors import ControlError
from planning.world import default_dataset_dir
from tags.frames import ned_body_to_flu, thesis_J

_BOAT = load_boat(default_dataset_dir() / "boat.yaml")


def _thesis_ned_derivatives(state: np.ndarray, force_n: float, torque_ned_nm: float,
                            boat: BoatConfig) -> np.ndarray:
    """The thesis's six-state model, transcribed literally (cg_ned body rates, map pose)."""
    _, _, theta, u, v, r = state
    m, izz = boat.mass_kg, boat.izz_kgm2
    d1, d2, d3, d4, d5 = boat.drag
    M = np.diag([m, m, izz])
    C_rb = np.array([[0, 0, -m * v], [0, 0, m * u], [m * v, -m * u, 0]])
    D = np.array([[d1 * abs(u), 0, 0], [0, d2 * abs(v), d3 * abs(v)],
                  [0, d4 * abs(r), d5 * abs(r)]])
    q = np.array([u, v, r])
    q_dot = np.linalg.solve(M, np.array([force_n, 0.0, torque_ned_nm]) - (C_rb + D) @ q)
    return np.concatenate([thesis_J(theta) @ q, q_dot])


def _rk4(f, x: np.ndarray, dt: float) -> np.ndarray:
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_flu_model_and_the_thesis_ned_model_trace_the_same_map_trajectory(boat: BoatConfig
                                                                          ) -> None:
    dt = 0.01
    ours = np.array([0.5, -0.3, 0.4, 0.1, 0.05, 0.2])
    # Same physical state in the thesis's frame: v and r change sign, the pose does not.
    theirs = np.concatenate([ours[:3], ned_body_to_flu(ours[3:])])
    for k in range(600):
        # A CCW (FLU) torque that changes sign is -T in the thesis's clockwise convention.
        force, torque = 0.4, 0.05 * math.sin(0.01 * k)
        ours = step(ours, np.array([force, 0.0, torque]), boat, dt)
        theirs = _rk4(lambda x, f=force, t=torque: _thesis_ned_derivatives(x, f, -t, boat),
                      theirs, dt)
        np.testing.assert_allclose(ours[:3], theirs[:3], atol=1e-9)
        np.testing.assert_allclose(ours[3:], ned_body_to_flu(theirs[3:]), atol=1e-9)
    assert abs(ours[2] - 0.4) > 0.1  # the run really turned


def test_positive_flu_torque_turns_the_boat_counter_clockwise(boat: BoatConfig) -> None:
    state = np.zeros(6)
    for _ in range(200):
        state = step(state, np.array([0.3, 0.0, 0.05]), boat, 0.005)
    assert state[5] > 0 and state[2] > 0 and state[1] > 0


def test_constant_thrust_settles_at_sqrt_force_over_d1(boat: BoatConfig) -> None:
    state = np.array([0.0, 0.0, math.pi, 0.0, 0.0, 0.0])
    for _ in range(int(30 / 0.01)):
        state = step(state, np.array([0.5, 0.0, 0.0]), boat, 0.01)
    assert state[3] == pytest.approx(math.sqrt(0.5 / boat.drag[0]), rel=1e-3)
    assert state[3] == pytest.approx(steady_forward_speed_mps(0.5, boat), rel=1e-3)
    assert state[0] < -5.0 and abs(state[1]) < 1e-9  # heading pi drives toward -x


def test_unforced_boat_only_loses_kinetic_energy(boat: BoatConfig) -> None:
    state = np.array([0.0, 0.0, 0.0, 0.4, -0.1, 0.8])

    def energy(s: np.ndarray) -> float:
        return 0.5 * boat.mass_kg * (s[3] ** 2 + s[4] ** 2) + 0.5 * boat.izz_kgm2 * s[5] ** 2

    # Thesis D4 < 0 couples v and r, so check the no-coupling boat for strict decay.
    no_coupling = dataclasses.replace(boat, drag=(*boat.drag[:2], 0.0, 0.0, boat.drag[4]))
    previous = energy(state)
    for _ in range(400):
        state = step(state, np.zeros(3), no_coupling, 0.005)
        now = energy(state)
        assert now <= previous + 1e-12
        previous = now
    assert previous < 0.5 * energy(np.array([0, 0, 0, 0.4, -0.1, 0.8]))


def test_a_water_current_carries_an_idle_boat_at_the_current_speed(boat: BoatConfig) -> None:
    state = np.array([1.0, 0.0, 0.3, 0.0, 0.0, 0.0])
    for _ in range(int(60 / 0.02)):
        state = step(state, np.zeros(3), boat, 0.02, current_mps=(0.0, 0.2))
    velocity_map = derivatives(state, np.zeros(3), boat, (0.0, 0.2))[:2]
    # Purely quadratic drag closes the last cm/s slowly (~ m / (D t)).
    np.testing.assert_allclose(velocity_map, [0.0, 0.2], atol=0.015)
    assert state[1] > 9.0


def test_cg_and_base_link_states_convert_both_ways(boat: BoatConfig) -> None:
    base = np.array([0.3, -0.2, 2.0, 0.25, 0.03, -0.4])
    cg = base_to_cg(base, boat)
    np.testing.assert_allclose(cg_to_base(cg, boat), base, atol=1e-12)
    # The cg sits cg_offset (in base_link) from base_link, rotated by the heading.
    c, s = math.cos(2.0), math.sin(2.0)
    ox, oy = boat.cg_offset_m[0], boat.cg_offset_m[1]
    np.testing.assert_allclose(cg[:2] - base[:2], [c * ox - s * oy, s * ox + c * oy])


def test_allocation_matches_the_thesis_formula_with_clockwise_torque(boat: BoatConfig
                                                                     ) -> None:
    d_sep = boat.thruster_separation_m
    torque_flu = 0.02
    left, right = allocate_thrust(0.6, torque_flu, boat)
    torque_ned = -torque_flu
    assert left == pytest.approx(0.6 / 2 + torque_ned / d_sep)
    assert right == pytest.approx(0.6 / 2 - torque_ned / d_sep)
    np.testing.assert_allclose(thrusts_to_wrench(left, right, boat), [0.6, 0.0, torque_flu])


def test_saturated_allocation_keeps_torque_and_gives_up_surge(boat: BoatConfig) -> None:
    limits = (-0.9, 1.5)
    left, right = allocate_thrust(2.5, 0.05, boat, limits, limits)
    assert limits[0] <= left <= limits[1] and limits[0] <= right <= limits[1]
    assert thrusts_to_wrench(left, right, boat)[2] == pytest.approx(0.05)
    assert right == pytest.approx(1.5)


@settings(max_examples=200, deadline=None)
@given(st.floats(-5, 5), st.floats(-1, 1))
def test_allocation_never_exceeds_either_motor_range(force: float, torque: float) -> None:
    boat = _BOAT
    left, right = allocate_thrust(force, torque, boat, (-0.9, 1.5), (-0.7, 1.3))
    assert -0.9 - 1e-9 <= left <= 1.5 + 1e-9
    assert -0.7 - 1e-9 <= right <= 1.3 + 1e-9
    achieved = thrusts_to_wrench(left, right, boat)[2]
    # Torque keeps its sign and never grows.
    assert achieved * torque >= -1e-12 and abs(achieved) <= abs(torque) + 1e-9


def test_step_rejects_a_non_positive_time_step(boat: BoatConfig) -> None:
    with pytest.raises(ControlError, match="time step"):
        step(np.zeros(6), np.zeros(3), boat, 0.0)
