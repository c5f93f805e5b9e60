"""Closed-loop simulation: the boat docks, the records are consistent, the metrics are right."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.boat import BoatConfig
from control.controllers import make_controller
from control.docking import run_docking, wind_current
from control.errors import ControlError
from control.simulate import compute_metrics, is_docked, simulate_closed_loop
from planning.errors import PlanningFailedError
from planning.path import circle_path, straight_path
from planning.planners import plan_path
from planning.world import WorldConfig
from tags.frames import wrap_angle


@pytest.mark.parametrize("start", [(1.5, 1.0), (1.8, -2.0), (1.0, 0.0)])
def test_path_following_docks_the_boat_from_typical_starts(world: WorldConfig, boat: BoatConfig,
                                                           start: tuple[float, float]) -> None:
    path = plan_path(world, (*start, 0.0))
    result = simulate_closed_loop(boat, path, make_controller("path-following"),
                                  (*start, float(path.heading_rad[0])), 40.0)
    metrics = compute_metrics(result)
    assert result.docked and metrics.docked
    assert metrics.final_position_error_m <= 0.05
    assert metrics.final_heading_error_deg <= 10.0
    assert metrics.cross_track_max_m < 0.1
    assert metrics.duration_s == pytest.approx(result.docked_at_s)


def test_ideal_actuators_dock_from_a_start_the_saturated_motors_miss(world: WorldConfig,
                                                                    boat: BoatConfig) -> None:
    path = plan_path(world, (1.9, 0.5, 0.0))
    start = (1.9, 0.5, float(path.heading_rad[0]))
    controller = make_controller("path-following", simulation_force=True)
    ideal = simulate_closed_loop(boat, path, controller, start, 40.0, ideal_actuators=True)
    motors = simulate_closed_loop(boat, path, controller, start, 40.0)
    assert ideal.docked and not motors.docked
    assert np.max(np.abs(motors.thrust_left_n)) <= boat.motor.max_thrust_n + 1e-9
    assert np.all(np.abs(motors.throttle_left) <= 1.0)


def test_recorded_accelerations_integrate_to_the_recorded_velocities(
        world: WorldConfig, boat: BoatConfig) -> None:
    path = plan_path(world, (1.5, 1.0, 0.0))
    result = simulate_closed_loop(boat, path, make_controller("path-following"),
                                  (1.5, 1.0, float(path.heading_rad[0])), 5.0, dt_s=0.002,
                                  stop_when_docked=False)
    dt = np.diff(result.t_s)
    for velocity, rate in ((result.u_mps, result.du_mps2), (result.v_mps, result.dv_mps2),
                           (result.r_radps, result.dr_radps2)):
        # Trapezoid rule between samples (the wrench changes at most once per step).
        predicted = velocity[:-1] + 0.5 * dt * (rate[:-1] + rate[1:])
        np.testing.assert_allclose(predicted, velocity[1:], atol=2e-3)
    heading_rate = np.diff(np.unwrap(result.psi_rad)) / dt
    np.testing.assert_allclose(heading_rate, 0.5 * (result.r_radps[:-1] + result.r_radps[1:]),
                               atol=1e-2)


def test_straight_line_run_reaches_the_thesis_terminal_speed(boat: BoatConfig) -> None:
    path = straight_path((0.0, 0.0), (30.0, 0.0))
    controller = make_controller("path-following", (5.0, 2.0, 0.1), simulation_force=True)
    result = simulate_closed_loop(boat, path, controller, (0.0, 0.0, 0.0), 15.0,
                                  ideal_actuators=True)
    assert result.u_mps[-1] == pytest.approx(math.sqrt(0.75 / boat.drag[0]), rel=1e-3)
    assert np.max(result.cross_track_m) < 1e-9


def test_circle_run_has_a_steady_sideslip_and_small_path_error(boat: BoatConfig) -> None:
    path = circle_path((0.0, 0.0), 1.0, start_angle_rad=-math.pi / 2, sweep_rad=6 * math.pi)
    controller = make_controller("path-following", (0.5, 20.0, 5.0), simulation_force=True)
    result = simulate_closed_loop(boat, path, controller, (0.0, -1.0, 0.0), 30.0,
                                  ideal_actuators=True)
    late = result.t_s > 15.0
    assert np.max(result.cross_track_m[late]) < 0.05
    # The thesis's observation: in steady turning the bow does not point along the path.
    assert np.mean(result.v_mps[late]) != pytest.approx(0.0, abs=1e-3)


def test_controller_rate_holds_the_command_between_updates(world: WorldConfig,
                                                           boat: BoatConfig) -> None:
    path = plan_path(world, (1.5, 1.0, 0.0))
    result = simulate_closed_loop(boat, path, make_controller("path-following"),
                                  (1.5, 1.0, 0.0), 2.0, controller_rate_hz=5.0)
    changes = np.flatnonzero(np.diff(result.torque_cmd_nm) != 0) + 1
    assert np.all(np.isclose(result.t_s[changes] % 0.2, 0.0, atol=1e-9)
                  | np.isclose(result.t_s[changes] % 0.2, 0.2, atol=1e-9))


def test_light_cross_drift_still_docks_but_a_strong_one_blows_the_boat_off(
        world: WorldConfig, boat: BoatConfig) -> None:
    start = (1.5, 1.0, -1.87)
    light = run_docking(world, boat, start, duration_s=30.0, current_mps=wind_current(0.03, 90))
    strong = run_docking(world, boat, start, duration_s=30.0, current_mps=wind_current(0.1, 90))
    assert light.metrics.docked
    # The thesis's law has no current compensation: at creep speed a 0.1 m/s drift wins.
    assert not strong.metrics.docked
    assert strong.metrics.cross_track_max_m > 0.2


def test_docked_needs_position_heading_and_low_speed() -> None:
    assert is_docked(0.02, -0.03, math.pi - 0.1, 0.01)
    assert not is_docked(0.08, 0.0, math.pi, 0.0)
    assert not is_docked(0.0, 0.0, math.pi - math.radians(15), 0.0)
    assert not is_docked(0.0, 0.0, math.pi, 0.2)


def test_metrics_report_the_final_pose_error_against_the_dock(world: WorldConfig,
                                                              boat: BoatConfig) -> None:
    run = run_docking(world, boat, (1.8, -2.0, 1.57), duration_s=3.0)
    m = run.metrics
    assert not m.docked and m.duration_s == pytest.approx(3.0)
    assert m.final_position_error_m == pytest.approx(math.hypot(run.result.x_m[-1],
                                                                run.result.y_m[-1]))
    heading = abs(wrap_angle(run.result.psi_rad[-1] - math.pi))
    assert m.final_heading_error_deg == pytest.approx(math.degrees(heading))
    assert m.cross_track_rmse_m <= m.cross_track_max_m
    assert set(m.to_dict()) == {"cross_track_rmse_m", "cross_track_max_m",
                                "final_position_error_m", "final_heading_error_deg", "docked",
                                "duration_s"}


def test_docking_from_the_thesis_local_minimum_fails_before_simulating(
        world: WorldConfig, boat: BoatConfig) -> None:
    with pytest.raises(PlanningFailedError):
        run_docking(world, boat, (0.0, 2.5, -math.pi / 2))


def test_simulation_rejects_bad_durations(world: WorldConfig, boat: BoatConfig) -> None:
    path = straight_path((1.0, 0.0), (0.0, 0.0))
    with pytest.raises(ControlError):
        simulate_closed_loop(boat, path, make_controller("forward-angle"), (1, 0, 0), 0.0)
    with pytest.raises(ControlError):
        simulate_closed_loop(boat, path, make_controller("forward-angle"), (1, 0, 0), 1.0,
                             controller_rate_hz=0.0)


def test_grid_planner_lets_the_boat_dock_from_the_thesis_trap_start(world: WorldConfig,
                                                                    boat: BoatConfig) -> None:
    run = run_docking(world, boat, (0.0, 2.5, -math.pi / 2), planner="grid",
                      duration_s=40.0, ideal_actuators=True)
    assert run.metrics.docked
    assert run.metrics.cross_track_max_m < 0.1
