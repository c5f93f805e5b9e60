"""The simulated vehicle's sensors from berth's dynamics: the IMU as ArduPilot reports it."""

from __future__ import annotations

import math

import numpy as np

from control.boat import BoatConfig
from control.dynamics import cg_to_base, derivatives
from tags.types import FloatArray

__all__ = ["G_MPS2", "imu_reading_frd"]

G_MPS2 = 9.80665


def imu_reading_frd(state_cg: FloatArray, wrench: FloatArray, boat: BoatConfig,
                    rate_hz: float, rng: np.random.Generator
                    ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Return (specific force m/s^2, rate rad/s) in the IMU's FRD axes, with white noise.

    The boat is level (3-DOF): base_link's specific force is its planar acceleration
    (du - r v, dv + r u) plus +g up; boat.yaml's T_base_imu rotates it into the IMU
    frame (the lever arm is ignored), and ArduPilot reports FRD, so y and z flip. The
    noise per sample is the boat.yaml density times sqrt(rate).
    """
    d_cg = derivatives(state_cg, wrench, boat)
    base = cg_to_base(state_cg, boat)
    ox, oy = float(boat.cg_offset_m[0]), float(boat.cg_offset_m[1])
    u, v, r = float(base[3]), float(base[4]), float(base[5])
    # base_link body velocity is (u + r oy, v - r ox) of the cg's: differentiate it.
    du, dv = float(d_cg[3] + d_cg[5] * oy), float(d_cg[4] - d_cg[5] * ox)
    rig = boat.rig
    R_base_imu = np.asarray(rig.T_base_imu.rotation().matrix(), dtype=float)
    f_imu = R_base_imu.T @ np.array([du - r * v, dv + r * u, G_MPS2])
    w_imu = R_base_imu.T @ np.array([0.0, 0.0, r])
    f_imu += rig.imu.accel_noise_density * math.sqrt(rate_hz) * rng.standard_normal(3)
    w_imu += rig.imu.gyro_noise_density * math.sqrt(rate_hz) * rng.standard_normal(3)
    return ((float(f_imu[0]), -float(f_imu[1]), -float(f_imu[2])),
            (float(w_imu[0]), -float(w_imu[1]), -float(w_imu[2])))
