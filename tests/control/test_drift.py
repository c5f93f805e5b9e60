"""The drift observer (control/drift.py) and the hold's physics (control/hold.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.boat import load_boat
from control.drift import DriftGains, DriftObserver
from control.dynamics import base_to_cg, step
from control.hold import hold_limit, holdable
from planning.world import default_dataset_dir

BOAT = load_boat(default_dataset_dir() / "boat.yaml")


def _observe(current_mps: tuple[float, float], duration_s: float) -> tuple[float, float]:
    """Drive the plant through a slow S-turn in a current; return the observer's estimate."""
    observer = DriftObserver.for_boat(BOAT)
    state = base_to_cg(np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0]), BOAT)
    dt, control_every = 0.005, 10
    estimate = (0.0, 0.0)
    for k in range(round(duration_s / dt)):
        force, torque = 0.15, 0.01 * math.sin(0.3 * k * dt)
        if k % control_every == 0:
            estimate = observer.update((float(state[3]), float(state[4])), float(state[2]),
                                       float(state[5]), force, dt * control_every)
        state = step(state, np.array([force, 0.0, torque]), BOAT, dt, current_mps)
    return estimate


def test_observer_converges_to_the_current_the_hull_moves_through() -> None:
    # The boat starts at rest over ground, so at first it believes the water still; only
    # the drag on its way through the water tells the current apart from its own speed.
    estimate = _observe((0.03, -0.04), 25.0)
    assert estimate == pytest.approx((0.03, -0.04), abs=0.003)


def test_observer_reads_still_water_as_still() -> None:
    estimate = _observe((0.0, 0.0), 15.0)
    assert math.hypot(*estimate) < 0.002


def test_a_hold_beats_a_lateral_drift_the_passive_hull_cannot() -> None:
    limit = hold_limit(BOAT)
    # Bang-bang with a period of about two bow swings, a few cm/s of lateral drift.
    assert 1.0 < limit.period_s / limit.flip_s < 3.0
    assert 0.03 < limit.lateral_current_mps < 0.1
    # The limit balances the sway drag of the normal current it reports.
    assert BOAT.drag[1] * limit.lateral_current_mps ** 2 == pytest.approx(limit.lateral_force_n)
    # A stricter heading tolerance leaves less tilt for the thrust.
    assert hold_limit(BOAT, heading_tol_rad=math.radians(2.0)).lateral_force_n \
        < limit.lateral_force_n


def test_a_current_along_the_dock_axis_is_held_by_weathervaning() -> None:
    limit = hold_limit(BOAT)
    strong = 2 * limit.lateral_current_mps
    # Along the axis (either way) nothing is left across the hull; across it all is.
    assert holdable((strong, 0.0), limit, math.pi)
    assert holdable((-strong, 0.0), limit, math.pi)
    assert not holdable((0.0, strong), limit, math.pi)
    # Turning the bow 5 deg into a current 4 deg off the axis leaves none across.
    angle = math.radians(4.0)
    assert holdable((strong * math.cos(angle), strong * math.sin(angle)), limit, math.pi)


def _filtered(noise_mps: float, gains: DriftGains | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drive the plant from rest (surge force on at 1 s, a slow S-turn) in a current;
    return time, true cg body velocity and the filter's, at the 20 Hz control rate."""
    observer = DriftObserver.for_boat(BOAT, gains)
    rng = np.random.default_rng(5)
    state = base_to_cg(np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0]), BOAT)
    dt, control_every = 0.005, 10
    noise = np.zeros(2)
    times, truth, filtered = [], [], []
    for k in range(round(12.0 / dt)):
        t = k * dt
        force, torque = (0.3 if t >= 1.0 else 0.0), 0.01 * math.sin(0.5 * t)
        if k % control_every == 0:
            # An estimator's velocity noise is correlated over ~0.1 s (fg: 0.75 at 50 ms).
            noise = 0.75 * noise + math.sqrt(1 - 0.75 ** 2) * noise_mps * rng.standard_normal(2)
            measured = (float(state[3] + noise[0]), float(state[4] + noise[1]))
            args = (measured, float(state[2]), float(state[5]), force, dt * control_every)
            observer.update(*args)
            times.append(t)
            truth.append(state[3:5].copy())
            filtered.append(observer.ground_velocity_mps)
        state = step(state, np.array([force, 0.0, torque]), BOAT, dt, (0.03, -0.02))
    return np.array(times), np.array(truth), np.array(filtered)


def test_velocity_filter_averages_the_estimate_noise() -> None:
    # 2 cm/s of correlated noise is what fg's velocity carries (3 mm tag positions at
    # 15 Hz, a 0.05 m/s^2/sqrt(Hz) accelerometer); the course law multiplies it ~8x.
    t, truth, filtered = _filtered(0.02)
    _, _, measured = _filtered(0.02, DriftGains(velocity_noise_mps=0.0))
    settled = t > 2.0
    error = np.sqrt(np.mean((filtered[settled] - truth[settled]) ** 2))
    raw = np.sqrt(np.mean((measured[settled] - truth[settled]) ** 2))
    assert 0.015 < raw < 0.025
    assert error < 0.65 * raw


def test_velocity_filter_carries_the_thrust_without_lag() -> None:
    # The model predicts what the thrust does: noise-free, the filter follows the boat
    # accelerating from rest (a low-pass of the same smoothing lags it by cm/s).
    t, truth, filtered = _filtered(0.0, DriftGains(velocity_noise_mps=0.02))
    accelerating = (t > 1.0) & (t < 4.0)
    assert np.max(np.abs(filtered[accelerating] - truth[accelerating])) < 0.008


def test_velocity_filter_with_no_measurement_noise_is_the_measurement() -> None:
    _, truth, filtered = _filtered(0.0, DriftGains(velocity_noise_mps=0.0))
    assert filtered == pytest.approx(truth, abs=1e-12)
