"""Sensor models: IMU consistency with the truth, GPS and drone error statistics."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
import scipy.stats

from control.boat import load_boat
from planning.world import default_dataset_dir, load_world
from tags.frames import GRAVITY_MPS2
from tags.rig import ImuNoise
from tools.sim.config import SimConfig, Subsystem, subsystem_rngs
from tools.sim.motion import MotionModel, make_bobbing
from tools.sim.run import sample_stamps_ns
from tools.sim.sensors import (
    DroneNoise,
    GpsNoise,
    ImuTurnOn,
    dead_reckon,
    drone_truth,
    gauss_markov,
    imu_samples,
    map_to_geodetic,
    simulate_imu_errors,
)
from tools.sim.world import simulate_world

DATASET = default_dataset_dir()
# An IMU mounted rotated and off base_link, so the lever-arm terms are exercised too.
T_BASE_IMU = gtsam.Pose3(gtsam.Rot3.Ypr(0.3, 0.1, -0.2), np.array([0.05, -0.03, 0.04]))


@pytest.fixture(scope="module")
def docking_motion() -> MotionModel:
    config = SimConfig(seed=3, duration_s=8.0, images=False, progress=False)
    rngs = subsystem_rngs(config.seed)
    run = simulate_world(config, load_boat(DATASET / "boat.yaml"),
                         load_world(DATASET / "world.yaml"), rngs)
    r = run.result
    return MotionModel(r.t_s, r.x_m, r.y_m, r.psi_rad,
                       make_bobbing(config.waves, rngs[Subsystem.WAVES]))


def _error_after_5_s(model: MotionModel, errors_seed: int | None, turn_on: ImuTurnOn,
                     noise: ImuNoise) -> tuple[np.ndarray, float]:
    """Return the dead-reckoned IMU position error (3,) in map, m, and the span, s."""
    stamps = sample_stamps_ns(200.0, 5.0)
    motion = model.evaluate(1.0 + stamps * 1e-9)
    errors = None if errors_seed is None else simulate_imu_errors(
        len(stamps), 200.0, noise, turn_on, np.random.default_rng(errors_seed))
    samples = imu_samples(stamps, motion, T_BASE_IMU, errors)
    R_base_imu = T_BASE_IMU.rotation().matrix()
    position, velocity, _ = motion.point_kinematics(T_BASE_IMU.translation())
    estimate = dead_reckon(samples, motion.R_map_base[0] @ R_base_imu, position[0],
                           velocity[0])
    return estimate[-1] - position[-1], float(stamps[-1] - stamps[0]) * 1e-9


def _predicted_position_variance_m2(noise: ImuNoise, t_s: float) -> np.ndarray:
    """Return the per-axis (x, y, z in map) variance of dead-reckoned position after t_s.

    Double integration of white accel noise gives sigma_a^2 t^3 / 3 and of the accel bias
    random walk sigma_ab^2 t^5 / 20 on every axis. Gyro white noise makes the tilt a random
    walk, through which gravity leaks into x and y only: g^2 sigma_g^2 t^5 / 20, and the
    gyro bias random walk g^2 sigma_gb^2 t^7 / 252 (yaw error barely couples: the boat's
    accelerations are << g).
    """
    g = GRAVITY_MPS2
    common = (noise.accel_noise_density**2 * t_s**3 / 3
              + noise.accel_random_walk**2 * t_s**5 / 20)
    tilt = g**2 * (noise.gyro_noise_density**2 * t_s**5 / 20
                   + noise.gyro_random_walk**2 * t_s**7 / 252)
    return np.array([common + tilt, common + tilt, common])


def test_integrating_the_simulated_imu_from_the_true_initial_state_tracks_the_truth_over_5_s(
        docking_motion: MotionModel) -> None:
    """Dead-reckoning drift matches what boat.yaml's noise densities predict, per axis.

    Each axis' error over its predicted sigma is a standard normal, so the sum of squares
    over 64 seeds is chi-square with 128 (horizontal) and 64 (vertical) degrees of freedom;
    the accepted window is its central 99.98 %: 0.60-1.53x the predicted variance on x, y
    (0.77-1.24x on the drift's scale) and 0.47-1.79x on z (0.69-1.34x). Predicted after
    5 s: 0.69 m on x and y, 0.32 m on z (1 sigma).
    """
    noise = ImuNoise()
    clean, t_s = _error_after_5_s(docking_motion, None, ImuTurnOn(), noise)
    # Noise-free: only the integrator's second-order error remains (millimetres).
    assert float(np.linalg.norm(clean)) < 0.005
    no_bias = ImuTurnOn(0.0, 0.0)
    seeds = range(64)
    variance = _predicted_position_variance_m2(noise, t_s)
    z2 = np.array([_error_after_5_s(docking_motion, seed, no_bias, noise)[0] ** 2 / variance
                   for seed in seeds])
    for name, statistic, dof in (("horizontal", z2[:, :2].sum(), 2 * len(seeds)),
                                 ("vertical", z2[:, 2].sum(), len(seeds))):
        lo, hi = scipy.stats.chi2.ppf([1e-4, 1 - 1e-4], dof)
        print(f"IMU 5 s drift {name}: measured/predicted variance {statistic / dof:.2f} "
              f"(accepted {lo / dof:.2f}-{hi / dof:.2f})")
        assert lo < statistic < hi, name
    print(f"IMU 5 s drift: noise-free {float(np.linalg.norm(clean)) * 1000:.2f} mm, "
          f"predicted 1 sigma {np.sqrt(variance).round(2)} m (x, y, z)")


def test_an_imu_at_rest_reads_g_up_and_no_rotation() -> None:
    t = np.arange(0.0, 2.0, 0.005)
    model = MotionModel(t, np.full_like(t, 1.0), np.zeros_like(t), np.full_like(t, 0.4), None)
    stamps = sample_stamps_ns(200.0, 1.0)
    samples = imu_samples(stamps, model.evaluate(stamps * 1e-9), gtsam.Pose3(), None)
    np.testing.assert_allclose(samples[10].accel_mps2, [0.0, 0.0, GRAVITY_MPS2], atol=1e-9)
    np.testing.assert_allclose(samples[10].gyro_radps, 0.0, atol=1e-12)


def test_imu_white_noise_is_the_density_times_the_square_root_of_the_rate() -> None:
    noise = ImuNoise()
    errors = simulate_imu_errors(40000, 200.0, noise, ImuTurnOn(0.0, 0.0),
                                 np.random.default_rng(0))
    assert np.std(errors.accel_white_mps2) == pytest.approx(
        noise.accel_noise_density * math.sqrt(200.0), rel=0.03)
    assert np.std(errors.gyro_white_radps) == pytest.approx(
        noise.gyro_noise_density * math.sqrt(200.0), rel=0.03)


def test_gps_error_has_a_1_5_m_std_and_is_slowly_correlated() -> None:
    noise = GpsNoise()
    # 200 independent hour-long tracks at 5 Hz would be slow; 400 tracks of 10 minutes
    # each, each started stationary, estimate the same stationary statistics.
    rng = np.random.default_rng(11)
    tracks = np.stack([gauss_markov(3000, 0.2, noise.horizontal_std_m,
                                    noise.correlation_time_s, rng, 2) for _ in range(60)])
    assert np.std(tracks) == pytest.approx(1.5, rel=0.1)
    lag_1 = np.mean(tracks[:, 1:] * tracks[:, :-1]) / np.var(tracks)
    assert lag_1 > 0.99  # 0.2 s apart: almost the same error
    lag_tau = np.mean(tracks[:, 225:] * tracks[:, :-225]) / np.var(tracks)  # 45 s
    assert lag_tau == pytest.approx(math.exp(-1.0), abs=0.12)


def test_gps_positions_follow_the_map_bearing_east_and_north() -> None:
    world = load_world(DATASET / "world.yaml")
    origin = world.origin  # map +x points along map_x_bearing from north
    lat_lon = map_to_geodetic(np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0]]), origin)
    d_north = (lat_lon[1, 0] - lat_lon[0, 0]) * 111_132.0
    d_east = (lat_lon[1, 1] - lat_lon[0, 1]) * 111_320.0 * math.cos(
        math.radians(origin.latitude_deg))
    bearing = math.degrees(math.atan2(d_east, d_north)) % 360.0
    assert bearing == pytest.approx(origin.map_x_bearing_deg % 360.0, abs=0.2)
    assert math.hypot(d_east, d_north) == pytest.approx(100.0, rel=0.005)


def test_drone_truth_noise_is_2_6_mm_and_half_a_degree_and_the_pose_is_planar(
        docking_motion: MotionModel) -> None:
    stamps = sample_stamps_ns(30.0, 6.0)
    motion = docking_motion.evaluate(stamps * 1e-9)
    poses, errors = drone_truth(stamps, motion, DroneNoise(), np.random.default_rng(5))
    assert np.std(errors[:, :2]) == pytest.approx(0.0026, rel=0.1)
    assert math.degrees(float(np.std(errors[:, 2]))) == pytest.approx(0.5, rel=0.1)
    measured = np.array([p.T_map_base.translation() for p in poses])
    np.testing.assert_allclose(measured[:, :2] - motion.position_map_m[:, :2], errors[:, :2],
                               atol=1e-12)
    assert np.all(measured[:, 2] == 0.0)
