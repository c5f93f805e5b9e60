"""Sensor models on the true motion: IMU, GPS and the drone's overhead ground truth.

Pure functions of the true motion and a generator; each sensor gets its own generator
(split from the run's SeedSequence), so adding a sensor never changes another's noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np

from planning.world import GeoOrigin
from tags.frames import GRAVITY_MPS2
from tags.rig import ImuNoise
from tags.types import FloatArray, GpsFix, ImuSample, Pose3, TruthPose
from tools.sim.motion import BodyMotion

__all__ = [
    "DroneNoise",
    "GpsNoise",
    "ImuErrors",
    "ImuTurnOn",
    "dead_reckon",
    "drone_truth",
    "gauss_markov",
    "gps_fixes",
    "imu_samples",
    "map_to_geodetic",
    "simulate_imu_errors",
]

# WGS-84 ellipsoid.
_A_M = 6378137.0
_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class ImuTurnOn:
    """Per-axis standard deviation of the constant turn-on bias (thesis: the IMU "had some
    issues with not settling to an average of 0").

    Attributes:
        accel_bias_std_mps2: m/s^2.
        gyro_bias_std_radps: rad/s.
    """

    accel_bias_std_mps2: float = 0.05
    gyro_bias_std_radps: float = 0.003


@dataclass(frozen=True)
class ImuErrors:
    """What was added to the true IMU signals (for tests and reports), each (N, 3).

    Attributes:
        accel_bias_mps2, gyro_bias_radps: total bias (turn-on + random walk) per sample.
        accel_white_mps2, gyro_white_radps: the white noise per sample.
    """

    accel_bias_mps2: FloatArray
    gyro_bias_radps: FloatArray
    accel_white_mps2: FloatArray
    gyro_white_radps: FloatArray


def simulate_imu_errors(count: int, rate_hz: float, noise: ImuNoise, turn_on: ImuTurnOn,
                        rng: np.random.Generator) -> ImuErrors:
    """Draw white noise and bias (turn-on + random walk) for `count` IMU samples.

    Discrete white noise: sigma_d = sigma_c sqrt(rate); bias random walk:
    b_k+1 = b_k + sigma_rw sqrt(dt) n_k (Kalibr's conventions, boat.yaml's units).

    Args:
        count: number of samples.
        rate_hz: IMU rate, Hz.
        noise: continuous-time densities from boat.yaml.
        turn_on: turn-on bias spread.
        rng: the IMU's generator.
    """
    dt = 1.0 / rate_hz
    # Fixed draw order, one row of draws per sample: the first k samples of a longer run
    # are exactly those of a shorter one with the same seed.
    accel_on = rng.normal(0.0, turn_on.accel_bias_std_mps2, 3)
    gyro_on = rng.normal(0.0, turn_on.gyro_bias_std_radps, 3)
    draws = rng.standard_normal((count, 12))
    accel_white = draws[:, 0:3] * (noise.accel_noise_density * math.sqrt(rate_hz))
    gyro_white = draws[:, 3:6] * (noise.gyro_noise_density * math.sqrt(rate_hz))
    accel_steps = draws[:, 6:9] * (noise.accel_random_walk * math.sqrt(dt))
    gyro_steps = draws[:, 9:12] * (noise.gyro_random_walk * math.sqrt(dt))
    accel_steps[0] = 0.0
    gyro_steps[0] = 0.0
    return ImuErrors(accel_on + np.cumsum(accel_steps, axis=0),
                     gyro_on + np.cumsum(gyro_steps, axis=0), accel_white, gyro_white)


def imu_samples(stamps_ns: FloatArray, motion: BodyMotion, T_base_imu: Pose3,
                errors: ImuErrors | None) -> list[ImuSample]:
    """Return IMU samples in the IMU frame at the motion's sample times.

    Args:
        stamps_ns: (N,) integer stamps of the samples, ns.
        motion: the true motion at the same N times.
        T_base_imu: the IMU frame in base_link (lever arm included).
        errors: noise and bias to add, or None for perfect readings.
    """
    R_base_imu = np.asarray(T_base_imu.rotation().matrix())
    offset = np.asarray(T_base_imu.translation(), dtype=float)
    accel = motion.specific_force(R_base_imu, offset)
    gyro = motion.angular_rate(R_base_imu)
    if errors is not None:
        accel = accel + errors.accel_bias_mps2 + errors.accel_white_mps2
        gyro = gyro + errors.gyro_bias_radps + errors.gyro_white_radps
    return [ImuSample(int(s), accel[i].copy(), gyro[i].copy())
            for i, s in enumerate(np.asarray(stamps_ns, dtype=np.int64))]


@dataclass(frozen=True)
class GpsNoise:
    """A consumer receiver's slowly wandering error (thesis: "about 300% of the size of the
    boat", i.e. ~1.5 m, with "discrete jumps").

    Attributes:
        horizontal_std_m: stationary std of each horizontal axis, m.
        vertical_std_m: stationary std of altitude, m.
        correlation_time_s: Gauss-Markov time constant, s.
        white_std_m: small uncorrelated jitter on top, m.
    """

    horizontal_std_m: float = 1.5
    vertical_std_m: float = 3.0
    correlation_time_s: float = 45.0
    white_std_m: float = 0.1


def gauss_markov(count: int, dt_s: float, std: float, tau_s: float,
                 rng: np.random.Generator, dims: int = 1) -> FloatArray:
    """Return a first-order Gauss-Markov sequence (count, dims), started stationary.

    e_k+1 = phi e_k + std sqrt(1 - phi^2) n_k,  phi = exp(-dt / tau): the stationary
    std is `std` and the autocorrelation at lag L is phi^L.
    """
    phi = math.exp(-dt_s / tau_s)
    out = np.empty((count, dims))
    # Initial state first, then one row of drive per sample (prefix-stable, see IMU).
    initial = rng.normal(0.0, std, dims)
    drive = rng.standard_normal((count, dims)) * (std * math.sqrt(1.0 - phi * phi))
    if count:
        out[0] = initial
    for k in range(1, count):
        out[k] = phi * out[k - 1] + drive[k]
    return out


def map_to_geodetic(positions_map_m: FloatArray, origin: GeoOrigin) -> FloatArray:
    """Convert map positions (N, 3) to (latitude deg, longitude deg, altitude m) rows.

    map -> ENU is a rotation about z: map +x has bearing `map_x_bearing_deg` (clockwise
    from north), map +y is 90 deg counter-clockwise of it. ENU -> geodetic uses the local
    WGS-84 radii of curvature (metres over a pool are far inside the flat-earth limit).
    """
    p = np.asarray(positions_map_m, dtype=float).reshape(-1, 3)
    bearing = math.radians(origin.map_x_bearing_deg)
    x_enu = np.array([math.sin(bearing), math.cos(bearing)])
    y_enu = np.array([-math.cos(bearing), math.sin(bearing)])
    east = p[:, 0] * x_enu[0] + p[:, 1] * y_enu[0]
    north = p[:, 0] * x_enu[1] + p[:, 1] * y_enu[1]
    lat0 = math.radians(origin.latitude_deg)
    sin2 = math.sin(lat0) ** 2
    # Meridian (M) and prime-vertical (N) radii of curvature.
    r_n = _A_M / math.sqrt(1.0 - _E2 * sin2)
    r_m = r_n * (1.0 - _E2) / (1.0 - _E2 * sin2)
    lat = origin.latitude_deg + np.degrees(north / r_m)
    lon = origin.longitude_deg + np.degrees(east / (r_n * math.cos(lat0)))
    return np.column_stack([lat, lon, origin.altitude_m + p[:, 2]])


def gps_fixes(stamps_ns: FloatArray, positions_map_m: FloatArray, origin: GeoOrigin,
              noise: GpsNoise, rng: np.random.Generator) -> tuple[list[GpsFix], FloatArray]:
    """Return GPS fixes of the antenna positions and the map-frame error added to each.

    Args:
        stamps_ns: (N,) fix stamps, ns (uniform rate).
        positions_map_m: (N, 3) true antenna positions in map, m.
        origin: the map's geodetic origin.
        noise: the error model.
        rng: the GPS's generator.

    Returns:
        (fixes, errors (N, 3) in map, m).
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    n = len(stamps)
    dt = float(np.median(np.diff(stamps))) * 1e-9 if n > 1 else 0.2
    # Separate child generators per error term keep each prefix-stable in the run length.
    horizontal_rng, vertical_rng, white_rng = rng.spawn(3)
    horizontal = gauss_markov(n, dt, noise.horizontal_std_m, noise.correlation_time_s,
                              horizontal_rng, 2)
    vertical = gauss_markov(n, dt, noise.vertical_std_m, noise.correlation_time_s,
                            vertical_rng, 1)
    white = white_rng.normal(0.0, noise.white_std_m, (n, 3))
    errors = np.column_stack([horizontal, vertical]) + white
    geodetic = map_to_geodetic(np.asarray(positions_map_m) + errors, origin)
    h_var = noise.horizontal_std_m**2 + noise.white_std_m**2
    v_var = noise.vertical_std_m**2 + noise.white_std_m**2
    covariance = np.diag([h_var, h_var, v_var])
    fixes = [GpsFix(int(stamps[i]), float(geodetic[i, 0]), float(geodetic[i, 1]),
                    float(geodetic[i, 2]), covariance.copy()) for i in range(n)]
    return fixes, errors


@dataclass(frozen=True)
class DroneNoise:
    """The overhead drone's extraction error (thesis "State Estimation Validation").

    Attributes:
        position_std_m: per horizontal axis, m (2.6 mm).
        heading_std_rad: rad (0.5 deg).
    """

    position_std_m: float = 0.0026
    heading_std_rad: float = math.radians(0.5)


def drone_truth(stamps_ns: FloatArray, motion: BodyMotion, noise: DroneNoise,
                rng: np.random.Generator) -> tuple[list[TruthPose], FloatArray]:
    """Return the drone's measured planar poses of base_link and the errors added.

    The drone sees the boat from above: it measures x, y and heading only, so the
    published pose is level at the waterline (z = 0, no roll or pitch), as the thesis's
    colour-blob extraction produced.

    Returns:
        (truth poses, errors (N, 3): dx m, dy m, dheading rad).
    """
    n = len(motion.t_s)
    errors = rng.standard_normal((n, 3)) * np.array(
        [noise.position_std_m, noise.position_std_m, noise.heading_std_rad])
    out = []
    for i, stamp in enumerate(np.asarray(stamps_ns, dtype=np.int64)):
        x, y = motion.position_map_m[i, :2] + errors[i, :2]
        heading = motion.euler_rpy_rad[i, 2] + errors[i, 2]
        pose = gtsam.Pose3(gtsam.Rot3.Yaw(float(heading)), np.array([x, y, 0.0]))
        out.append(TruthPose(int(stamp), pose))
    return out, errors


def dead_reckon(samples: list[ImuSample], R_map_imu0: FloatArray, p_map_imu0: FloatArray,
                v_map_imu0: FloatArray) -> FloatArray:
    """Integrate IMU samples from a known initial state; return IMU positions (N, 3) in map.

    Trapezoidal in rotation and acceleration (second order in dt):
        R_k+1 = R_k Exp((w_k + w_k+1) dt / 2),   a_k = R_k f_k + g_map
        v_k+1 = v_k + (a_k + a_k+1) dt / 2,      p_k+1 = p_k + v_k dt + (a_k / 3 + a_k+1 / 6) dt^2

    Args:
        samples: IMU readings (specific force and rate in the IMU frame), uniform rate.
        R_map_imu0, p_map_imu0, v_map_imu0: the IMU's true orientation, position (m) and
            velocity (m/s) in map at the first sample.
    """
    gravity = np.array([0.0, 0.0, -GRAVITY_MPS2])
    R = np.asarray(R_map_imu0, dtype=float).copy()
    p = np.asarray(p_map_imu0, dtype=float).copy()
    v = np.asarray(v_map_imu0, dtype=float).copy()
    out = np.empty((len(samples), 3))
    out[0] = p
    for k in range(len(samples) - 1):
        a, b = samples[k], samples[k + 1]
        dt = (b.stamp_ns - a.stamp_ns) * 1e-9
        R_next = R @ gtsam.Rot3.Expmap(0.5 * (a.gyro_radps + b.gyro_radps) * dt).matrix()
        acc_a = R @ a.accel_mps2 + gravity
        acc_b = R_next @ b.accel_mps2 + gravity
        p = p + v * dt + (acc_a / 3.0 + acc_b / 6.0) * dt * dt
        v = v + 0.5 * (acc_a + acc_b) * dt
        R = R_next
        out[k + 1] = p
    return out
