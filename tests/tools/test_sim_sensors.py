"""Sensor models: IMU consistency with the truth, GPS and drone error statistics."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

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


def _drift_after_5_s(model: MotionModel, errors_seed: int | None, turn_on: ImuTurnOn,
                     noise: ImuNoise) -> float:
    stamps = sample_stamps_ns(200.0, 5.0)
    motion = model.evaluate(1.0 + stamps * 1e-9)
    errors = None if errors_seed is None else simulate_imu_errors(
        len(stamps), 200.0, noise, turn_on, np.random.default_rng(errors_seed))
    samples = imu_samples(stamps, motion, T_BASE_IMU, errors)
    R_base_imu = T_BASE_IMU.rotation().matrix()
    position, velocity, _ = motion.point_kinematics(T_BASE_IMU.translation())
    estimate = dead_reckon(samples, motion.R_map_base[0] @ R_base_imu, position[0],
                           velocity[0])
    return float(np.linalg.norm(estimate[-1] - position[-1]))


def test_integrating_the_simulated_imu_from_the_true_initial_state_tracks_the_truth_over_5_s(
        docking_motion: MotionModel) -> None:
    noise = ImuNoise()
    clean = _drift_after_5_s(docking_motion, None, ImuTurnOn(), noise)
    # Noise-free: only the integrator's second-order error remains (millimetres).
    assert clean < 0.005
    # With boat.yaml's white noise and random walk (no turn-on bias) the drift is what the
    # densities predict: accel sigma_c t^1.5/sqrt(3) plus gravity leaking through the gyro
    # error, g sigma_g t^2.5/sqrt(20), about 0.3 + 0.6 m (1 sigma, per axis) after 5 s.
    no_bias = ImuTurnOn(0.0, 0.0)
    drifts = [_drift_after_5_s(docking_motion, seed, no_bias, noise) for seed in range(8)]
    predicted = math.hypot(0.05 * 5**1.5 / math.sqrt(3),
                           GRAVITY_MPS2 * 0.005 * 5**2.5 / math.sqrt(20))
    assert 0.2 * predicted < float(np.median(drifts)) < 3.0 * predicted
    print(f"IMU 5 s drift: noise-free {clean * 1000:.2f} mm, with noise median "
          f"{np.median(drifts):.2f} m (predicted 1-sigma/axis {predicted:.2f} m)")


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
