"""The simulated vehicle's sensors from berth's dynamics: the IMU as ArduPilot reports it."""

from __future__ import annotations

import math

import numpy as np

from control.boat import BoatConfig
from control.dynamics import cg_to_base
from tags.frames import flu_to_frd
from tags.types import FloatArray

__all__ = ["G_MPS2", "imu_reading_frd", "map_velocity_mps"]

G_MPS2 = 9.80665


def map_velocity_mps(state_cg: FloatArray, boat: BoatConfig) -> FloatArray:
    """Return base_link's velocity over ground in map (x, y), m/s."""
    base = cg_to_base(state_cg, boat)
    c, s = math.cos(float(base[2])), math.sin(float(base[2]))
    u, v = float(base[3]), float(base[4])
    return np.array([c * u - s * v, s * u + c * v])


def imu_reading_frd(state_cg: FloatArray, accel_map_mps2: FloatArray, boat: BoatConfig,
                    rate_hz: float, rng: np.random.Generator
                    ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Return (specific force m/s^2, rate rad/s) in the IMU's FRD axes, with white noise.

    Args:
        state_cg: the cg state now.
        accel_map_mps2: base_link's mean acceleration in map (x, y) since the last sample,
            from the change of its velocity, so wall contact shows as it would on the boat.
        boat: the boat (T_base_imu, IMU noise).
        rate_hz: the stream rate (noise per sample is density * sqrt(rate)).
        rng: noise source.

    The boat is level (3-DOF): the specific force is the acceleration plus +g up, rotated
    into base_link and then the IMU frame (lever arm ignored); ArduPilot reports FRD, so
    y and z flip.
    """
    base = cg_to_base(state_cg, boat)
    heading, r = float(base[2]), float(base[5])
    c, s = math.cos(heading), math.sin(heading)
    ax, ay = float(accel_map_mps2[0]), float(accel_map_mps2[1])
    rig = boat.rig
    R_base_imu = np.asarray(rig.T_base_imu.rotation().matrix(), dtype=float)
    f_imu = R_base_imu.T @ np.array([c * ax + s * ay, -s * ax + c * ay, G_MPS2])
    w_imu = R_base_imu.T @ np.array([0.0, 0.0, r])
    f_imu += rig.imu.accel_noise_density * math.sqrt(rate_hz) * rng.standard_normal(3)
    w_imu += rig.imu.gyro_noise_density * math.sqrt(rate_hz) * rng.standard_normal(3)
    f_frd, w_frd = flu_to_frd(f_imu), flu_to_frd(w_imu)
    return ((float(f_frd[0]), float(f_frd[1]), float(f_frd[2])),
            (float(w_frd[0]), float(w_frd[1]), float(w_frd[2])))
