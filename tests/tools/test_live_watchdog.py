"""The live watchdog detects faults from events, not long timeouts, and ignores stalls."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tags.frames import pose2d_to_pose3, pose3_to_pose2d
from tags.types import ImuSample, StateEstimate
from tools.live.inputs import unwrap_us
from tools.live.outputs import propagate
from tools.live.watchdog import Input, Watchdog, WatchdogLimits

MS = 1_000_000
T0 = 10**12


class World:
    """Streams as the vehicle sim sends them: IMU at 50 Hz, servo time at 25 Hz, camera
    at 15 Hz, all on one clock (the autopilot's equals the companion's here)."""

    def __init__(self) -> None:
        self.dog = Watchdog(WatchdogLimits())
        self.t_ns = T0
        self.camera_on = self.imu_on = True

    def run(self, seconds: float, tags: bool = True) -> list[tuple[int, tuple[Input, ...]]]:
        """Advance in 1 ms ticks; deliver what is due; return (t, failing) at each tick."""
        out = []
        for _ in range(int(seconds * 1000)):
            self.t_ns += MS
            k = (self.t_ns - T0) // MS
            self.dog.on_link(self.t_ns)
            if self.imu_on and k % 20 == 0:
                self.dog.on_imu(self.t_ns, self.t_ns)
            if k % 40 == 0:
                self.dog.on_vehicle_time(self.t_ns)
            if self.camera_on and k % 67 == 0:
                self.dog.on_frame(self.t_ns)
                self.dog.on_estimate(3 if tags else 0, lost=False)
            out.append((self.t_ns, self.dog.failing(self.t_ns)))
        return out

    def stall(self, seconds: float) -> None:
        """Deliver nothing (the whole simulator is descheduled), then the backlog at once."""
        start = self.t_ns
        self.t_ns += int(seconds * 1e9)
        for t in range(start + MS, self.t_ns + 1, MS):
            k = (t - T0) // MS
            if k % 20 == 0:
                self.dog.on_imu(t, t)
            if k % 40 == 0:
                self.dog.on_vehicle_time(t)
            if k % 67 == 0:
                self.dog.on_frame(t)
                self.dog.on_estimate(3, lost=False)
        self.dog.on_link(self.t_ns)


def _first(failing: list[tuple[int, tuple[Input, ...]]], what: Input) -> float | None:
    for t, inputs in failing:
        if what in inputs:
            return (t - T0) * 1e-6
    return None


def test_a_stalled_camera_trips_one_period_and_the_margin_after_its_last_frame() -> None:
    world = World()
    assert not any(f for _, f in world.run(1.0)[-500:])
    world.camera_on = False
    stopped_ms = (world.t_ns - T0) / MS
    trip = _first(world.run(0.5), Input.CAMERA)
    last = 67 * math.floor(stopped_ms / 67)
    # The frame due at last + 67 ms is missing once both clocks pass it by 40 ms (+ grace).
    assert trip is not None and last + 67 + 40 < trip <= last + 67 + 40 + 20


def test_a_stopped_imu_trips_on_the_vehicles_own_clock() -> None:
    world = World()
    world.run(1.0)
    world.imu_on = False
    stopped_ms = (world.t_ns - T0) / MS
    trip = _first(world.run(0.5), Input.IMU)
    # Last sample at 1000 ms; due at 1020; overdue by > 40 ms once servo time passes 1060.
    assert trip is not None and stopped_ms + 60 < trip <= stopped_ms + 60 + 45


def test_a_whole_simulator_stall_trips_nothing_but_a_long_silence_is_link_loss() -> None:
    world = World()
    world.run(1.0)
    world.stall(0.3)  # 300 ms of nothing, then the backlog: no evidence clock moved
    assert world.dog.failing(world.t_ns) == ()
    assert not any(f for _, f in world.run(0.3))
    world.camera_on = world.imu_on = False
    silent = World()
    silent.run(1.0)
    silent.t_ns += int(0.6e9)  # nothing at all for 0.6 s > link_s
    assert silent.dog.failing(silent.t_ns) == (Input.LINK,)


def test_a_sample_read_just_after_a_later_one_on_another_socket_is_not_a_fault() -> None:
    dog = Watchdog(WatchdogLimits())
    for k in range(20):
        t = T0 + k * 67 * MS
        dog.on_frame(t)
        dog.on_imu(t, t)
        dog.on_vehicle_time(t)
        dog.on_link(t)
        dog.on_estimate(2, lost=False)
    last = T0 + 19 * 67 * MS
    # The IMU socket delivered 150 ms of samples before the camera socket's frame: the
    # IMU's clock says the frame is late, the wall clock (within its grace) does not.
    dog.on_imu(last + 150 * MS, last + 150 * MS)
    assert Input.CAMERA not in dog.failing(last + 67 * MS + 50 * MS)
    assert Input.CAMERA in dog.failing(last + 67 * MS + 60 * MS)


def test_two_frames_without_an_accepted_tag_make_the_estimate_unhealthy() -> None:
    world = World()
    world.run(1.0)
    one = world.run(0.067, tags=False)  # one tagless frame: coasting on the IMU is fine
    assert not any(Input.ESTIMATE in f for _, f in one)
    trip = _first(world.run(0.1, tags=False), Input.ESTIMATE)
    assert trip is not None
    world.dog.on_estimate(3, lost=True)  # the estimator's own verdict counts too
    assert Input.ESTIMATE in world.dog.failing(world.t_ns)


def test_watchdog_sends_neutral_then_releases_and_recovers_after_the_hold() -> None:
    world = World()
    world.run(1.0)
    assert world.dog.update(world.t_ns)
    world.camera_on = False
    for t, _ in world.run(0.2):
        world.dog.update(t)
    tripped = world.dog.tripped_at_ns
    assert tripped is not None and world.dog.neutral_phase(tripped + 100 * MS) == "neutral"
    assert world.dog.neutral_phase(tripped + 400 * MS) == "release"
    world.camera_on = True
    verdicts = [world.dog.update(t) for t, _ in world.run(0.8)]
    # Healthy again within a frame; commands only after recover_s (0.5 s) of health.
    assert not any(verdicts[:450]) and verdicts[-1]
    assert [inputs for _, inputs in world.dog.trips] == [("camera",)]


def test_jitter_reports_how_overdue_each_stream_was_judged() -> None:
    world = World()
    world.run(2.0)
    jitter = world.dog.jitter_ms()
    assert jitter["imu_lateness"]["n"] > 50 and jitter["imu_lateness"]["max"] < 0
    assert jitter["camera_period"]["ms"] == pytest.approx(67.0)


def test_unwrap_restores_a_32_bit_stamp_near_its_reference() -> None:
    reference = 5 * 2**32 + 100
    assert unwrap_us(50, reference) == 5 * 2**32 + 50
    assert unwrap_us(2**32 - 10, reference) == 5 * 2**32 - 10


def test_odometry_propagation_turns_and_accelerates_with_the_imu() -> None:
    estimate = StateEstimate(T0, pose2d_to_pose3(1.0, 2.0, 0.0), np.zeros(3), np.zeros(3),
                             np.eye(6) * 1e-4)
    # 0.1 s of samples at 100 Hz: yaw rate 0.5 rad/s CCW, 1 m/s^2 forward specific force.
    samples = [ImuSample(T0 + k * 10 * MS, np.array([1.0, 0.0, 9.80665]),
                         np.array([0.0, 0.0, 0.5])) for k in range(1, 11)]
    carried = propagate(estimate, samples, T0 + 100 * MS, np.eye(3))
    assert carried is not None and carried.stamp_ns == T0 + 100 * MS
    x, y, heading = pose3_to_pose2d(carried.T_map_base)
    assert heading == pytest.approx(0.05, abs=1e-9)
    assert x - 1.0 == pytest.approx(0.5 * 1.0 * 0.1**2, rel=0.05)  # x = a t^2 / 2
    assert float(carried.velocity_map_mps[0]) == pytest.approx(0.1, rel=0.02)
    assert 0 < y - 2.0 < 1e-3  # the turn bends the path left
    # Samples older than the estimate are skipped; a lost estimate is not carried.
    assert propagate(estimate, samples, T0, np.eye(3)).T_map_base.equals(  # type: ignore[union-attr]
        estimate.T_map_base, 1e-12)
    from dataclasses import replace

    assert propagate(replace(estimate, lost=True), samples, T0 + 100 * MS, np.eye(3)) is None
