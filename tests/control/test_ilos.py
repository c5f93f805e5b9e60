"""The ilos docking controller and the controller-side allocator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.allocation import allocate
from control.boat import load_boat
from control.controllers import PathFollowingController, make_controller
from control.ilos import Health, IlosController, estimate_health
from control.state import PlanarState
from planning.path import straight_path
from planning.world import default_dataset_dir
from tags.frames import pose2d_to_pose3
from tags.types import StateEstimate

APPROACH = straight_path((1.5, 0.0), (0.0, 0.0))
BOAT = load_boat(default_dataset_dir() / "boat.yaml")


def test_registry_builds_ilos_with_gains() -> None:
    controller = make_controller("ilos", [0.4, 0.2, 2.0, 0.8])
    assert isinstance(controller, IlosController)
    assert controller.gains.lookahead_m == 0.4


def test_lost_estimate_stops_then_backs_off() -> None:
    controller = IlosController()
    state = PlanarState(0.5, 0.0, math.pi, u_mps=0.1)
    force, _ = controller.compute(state, APPROACH, 0.0)
    assert force > 0
    force_lost, _ = controller.compute(state, APPROACH, 0.5, Health.LOST)
    assert force_lost == 0.0
    force_back, _ = controller.compute(state, APPROACH, 0.5 + controller.gains.back_off_after_s
                                       + 0.1, Health.LOST)
    assert force_back < 0


def test_command_reads_the_lost_flag_of_the_estimate() -> None:
    estimate = StateEstimate(0, pose2d_to_pose3(0.5, 0.0, math.pi), np.zeros(3), np.zeros(3),
                             lost=True)
    assert estimate_health(estimate) is Health.LOST
    force, _ = IlosController().command(estimate, APPROACH, 0.0)
    assert force == 0.0


def test_degraded_estimate_halves_the_speed_reference() -> None:
    state = PlanarState(1.2, 0.0, math.pi)
    ok = IlosController()
    degraded = IlosController()
    ok.compute(state, APPROACH, 0.0)
    degraded.compute(state, APPROACH, 0.0, Health.DEGRADED)
    assert degraded.debug[4] == pytest.approx(0.5 * ok.debug[4])


def test_yaw_rate_noise_is_not_turned_into_torque() -> None:
    # Gyro-like noise on r (0.05 rad/s, the 200 Hz white noise of boat.yaml's gyro).
    rng = np.random.default_rng(3)
    ilos, thesis = IlosController(period_s=0.05), PathFollowingController()
    torques_ilos, torques_thesis = [], []
    for k in range(200):
        state = PlanarState(1.0, 0.0, math.pi, u_mps=0.1,
                            r_radps=float(rng.normal(0.0, 0.05)))
        torques_ilos.append(ilos.compute(state, APPROACH, 0.05 * k)[1])
        torques_thesis.append(thesis.compute(state, APPROACH)[1])
    # Unfiltered, the damping term alone would give 2 zeta wn Izz 0.05 = 0.022 N m.
    assert np.std(torques_ilos) < 0.015
    assert np.std(torques_ilos) < 0.1 * np.std(torques_thesis)


def test_arrival_is_slow() -> None:
    controller = IlosController()
    for x in (0.15, 0.1, 0.05):
        controller.compute(PlanarState(x, 0.0, math.pi, u_mps=0.04), APPROACH, None)
        assert 0 < controller.debug[4] <= 0.05


def test_turn_on_the_spot_makes_no_net_surge() -> None:
    allocation = allocate(0.0, 0.3, BOAT)
    assert allocation.left_n + allocation.right_n == pytest.approx(0.0, abs=1e-9)
    assert allocation.right_n > 0 > allocation.left_n
    assert allocation.saturated


def test_allocation_inverts_the_motor_dead_zone() -> None:
    allocation = allocate(0.05, 0.0, BOAT)
    assert abs(allocation.throttle_left) > BOAT.motor.dead_zone
    assert abs(allocation.throttle_right) > BOAT.motor.dead_zone
    assert not allocation.saturated
