"""A simulated excitation run for system identification: random throttle steps, noisy poses.

The plant is the dock-sim loop's (`tools.docking.loop`): the cg model (control.dynamics,
RK4 at 5 ms), the motor curve with the sagging battery and 3 % thrust noise per step,
a steady water drift plus a wave orbital velocity. The commands are a multi-level random
step sequence (the usual system-identification input for a nonlinear plant: PRBS only
excites two levels): every 1-4 s a new common throttle (ahead and astern alike) and a new
differential, with coasting (both motors off) a fifth of the time so the drag shows in
free deceleration, and turns at speed so sway and the D3/D4 couplings are excited. The
boat runs in open water (no walls): a 60 s run covers some 10 m, more than the thesis's
2.5 x 5 m pool.
Poses are base_link truth at `pose_rate_hz` with Gaussian noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control.boat import BoatConfig
from control.dynamics import base_to_cg, cg_to_base, step, thrusts_to_wrench
from control.motor import MotorSide, battery_voltage_v, throttle_to_thrust_n
from control.sysid import InputKind, SysidLog
from tags.frames import wrap_angle

__all__ = ["ExcitationConfig", "simulate_excitation"]

# Tuned on development seeds 1-8 (D3, the sway coupling, is the hard one): reversing as
# much as driving ahead flips the sign of m u r, which separates D3 |v| r from D2 |v| v;
# wide differentials turn at speed. Faster switching (holds under 1 s) made D3 worse.
HOLD_S = (1.0, 4.0)
COAST_FRACTION = 0.2
COMMON = (-1.0, 1.0)
DIFF = 0.8


@dataclass(frozen=True)
class ExcitationConfig:
    """One excitation run.

    Attributes:
        duration_s: length, s.
        pose_rate_hz: pose log rate, Hz.
        command_rate_hz: rate the commands are logged and may change, Hz.
        pose_noise_m, heading_noise_rad: 1-sigma noise on the logged poses.
        current_max_mps: the steady drift is drawn uniformly up to this, any direction, m/s.
        wave_amplitude_mps, wave_period_s: orbital velocity of the waves (as dock-sim).
        thrust_noise: multiplicative 1-sigma thrust noise per 5 ms step (as dock-sim).
        dt_s: plant step, s.
        seed: seed of every draw.
    """

    duration_s: float = 60.0
    pose_rate_hz: float = 5.0
    command_rate_hz: float = 10.0
    pose_noise_m: float = 0.01
    heading_noise_rad: float = 0.01
    current_max_mps: float = 0.05
    wave_amplitude_mps: float = 0.02
    wave_period_s: float = 2.5
    thrust_noise: float = 0.03
    dt_s: float = 0.005
    seed: int = 0


def _command_sequence(config: ExcitationConfig, rng: np.random.Generator
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (t_s, throttle_left, throttle_right) at the command rate: random steps."""
    period = 1.0 / config.command_rate_hz
    t = np.arange(0.0, config.duration_s + 1e-9, period)
    left = np.zeros_like(t)
    right = np.zeros_like(t)
    i = 0
    while i < len(t):
        hold = max(1, round(float(rng.uniform(*HOLD_S)) / period))
        if rng.uniform() < COAST_FRACTION:
            common, diff = 0.0, 0.0                       # coast
        else:
            common = float(rng.uniform(*COMMON))
            diff = float(rng.uniform(-DIFF, DIFF))
        left[i:i + hold] = np.clip(common - diff, -1.0, 1.0)
        right[i:i + hold] = np.clip(common + diff, -1.0, 1.0)
        i += hold
    return t, left, right


def simulate_excitation(boat: BoatConfig, config: ExcitationConfig | None = None
                        ) -> tuple[SysidLog, dict[str, float]]:
    """Simulate an excitation run and return its log and the true nuisance values.

    Args:
        boat: the simulated boat (its drag and gains are the truth a fit should recover).
        config: the run.

    Returns:
        The log (throttle commands, noisy base_link poses) and {current_x_mps,
        current_y_mps}: the drift drawn for the run.
    """
    config = config or ExcitationConfig()
    rng_cmd, rng_plant, rng_pose, rng_env = (np.random.default_rng(s) for s in
                                             np.random.SeedSequence(config.seed).spawn(4))
    command_t, left_cmd, right_cmd = _command_sequence(config, rng_cmd)
    speed = float(rng_env.uniform(0.0, config.current_max_mps))
    heading = float(rng_env.uniform(-math.pi, math.pi))
    drift = np.array([speed * math.cos(heading), speed * math.sin(heading)])
    wave_phase = float(rng_env.uniform(0.0, 2.0 * math.pi))
    wave_dir = float(rng_env.uniform(-math.pi, math.pi))
    wave_axis = np.array([math.cos(wave_dir), math.sin(wave_dir)])
    dt = config.dt_s
    steps = round(config.duration_s / dt)
    pose_every = max(1, round(1.0 / (config.pose_rate_hz * dt)))
    command_every = max(1, round(1.0 / (config.command_rate_hz * dt)))
    state = base_to_cg(np.array([0.0, 0.0, float(rng_env.uniform(-math.pi, math.pi)),
                                 0.0, 0.0, 0.0]), boat)
    poses: list[list[float]] = []
    for k in range(steps + 1):
        t = k * dt
        if k % pose_every == 0:
            base = cg_to_base(state, boat)
            poses.append([t, float(base[0]), float(base[1]), float(base[2])])
        if k == steps:
            break
        j = min(k // command_every, len(command_t) - 1)
        voltage = battery_voltage_v(boat.motor, t)
        thrusts = [throttle_to_thrust_n(boat.motor, side, float(cmd[j]), voltage)
                   * (1.0 + config.thrust_noise * float(rng_plant.standard_normal()))
                   for side, cmd in ((MotorSide.LEFT, left_cmd), (MotorSide.RIGHT, right_cmd))]
        current = drift + config.wave_amplitude_mps * math.sin(
            2.0 * math.pi * t / config.wave_period_s + wave_phase) * wave_axis
        state = step(state, thrusts_to_wrench(thrusts[0], thrusts[1], boat), boat, dt, current)
    table = np.array(poses)
    count = len(table)
    noisy_psi = np.asarray(wrap_angle(table[:, 3] + config.heading_noise_rad
                                      * rng_pose.standard_normal(count)))
    log = SysidLog(
        pose_t_s=table[:, 0],
        x_m=table[:, 1] + config.pose_noise_m * rng_pose.standard_normal(count),
        y_m=table[:, 2] + config.pose_noise_m * rng_pose.standard_normal(count),
        psi_rad=noisy_psi, command_t_s=command_t, left=left_cmd, right=right_cmd,
        kind=InputKind.THROTTLE)
    return log, {"current_x_mps": float(drift[0]), "current_y_mps": float(drift[1])}
