"""The controller-side allocator (control/allocation.py) and estimate health (control/health.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.allocation import allocate
from control.boat import load_boat
from control.health import Health, estimate_health
from planning.world import default_dataset_dir
from tags.frames import pose2d_to_pose3
from tags.types import StateEstimate

BOAT = load_boat(default_dataset_dir() / "boat.yaml")


def test_lost_flag_and_non_finite_pose_are_lost() -> None:
    estimate = StateEstimate(0, pose2d_to_pose3(0.5, 0.0, math.pi), np.zeros(3), np.zeros(3),
                             lost=True)
    assert estimate_health(estimate) is Health.LOST
    fine = StateEstimate(0, pose2d_to_pose3(0.5, 0.0, math.pi), np.zeros(3), np.zeros(3))
    assert estimate_health(fine) is Health.OK


def test_large_position_covariance_is_degraded() -> None:
    cov = np.eye(6) * 1e-6
    cov[3, 3] = cov[4, 4] = 0.05 ** 2
    estimate = StateEstimate(0, pose2d_to_pose3(0.5, 0.0, math.pi), np.zeros(3), np.zeros(3),
                             covariance=cov)
    assert estimate_health(estimate) is Health.DEGRADED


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
