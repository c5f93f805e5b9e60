"""The 6-DOF motion: derivatives agree with the pose, bobbing stays in its envelope."""

from __future__ import annotations

import math

import numpy as np

from tools.sim.motion import MotionModel, WaveSettings, make_bobbing


def _model(seed: int = 1) -> MotionModel:
    t = np.arange(0.0, 12.0, 0.005)
    x = 0.4 * np.sin(0.3 * t)
    y = 0.15 * t
    heading = 0.6 * np.sin(0.7 * t) + 0.1 * t
    return MotionModel(t, x, y, heading, make_bobbing(WaveSettings(), np.random.default_rng(seed)))


def test_angular_velocity_and_acceleration_match_finite_differences_of_the_pose() -> None:
    model = _model()
    t = np.linspace(1.0, 11.0, 40)
    h = 1e-5
    now, ahead, behind = model.evaluate(t), model.evaluate(t + h), model.evaluate(t - h)
    R_dot = (ahead.R_map_base - behind.R_map_base) / (2 * h)
    # [w]x = R^T R' in the body frame.
    W = np.einsum("nji,njk->nik", now.R_map_base, R_dot)
    omega = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
    np.testing.assert_allclose(omega, now.omega_base_radps, atol=1e-7)
    alpha = (ahead.omega_base_radps - behind.omega_base_radps) / (2 * h)
    np.testing.assert_allclose(alpha, now.alpha_base_radps2, atol=1e-6)
    velocity = (ahead.position_map_m - behind.position_map_m) / (2 * h)
    np.testing.assert_allclose(velocity, now.velocity_map_mps, atol=1e-7)
    accel = (ahead.velocity_map_mps - behind.velocity_map_mps) / (2 * h)
    np.testing.assert_allclose(accel, now.accel_map_mps2, atol=1e-6)


def test_a_lever_arm_point_moves_as_the_rigid_body_says() -> None:
    model = _model(2)
    t = np.linspace(1.0, 11.0, 40)
    h = 1e-5
    arm = np.array([0.12, -0.05, 0.04])
    _, v, a = model.evaluate(t).point_kinematics(arm)
    p_ahead, v_ahead, _ = model.evaluate(t + h).point_kinematics(arm)
    p_behind, v_behind, _ = model.evaluate(t - h).point_kinematics(arm)
    np.testing.assert_allclose((p_ahead - p_behind) / (2 * h), v, atol=1e-7)
    np.testing.assert_allclose((v_ahead - v_behind) / (2 * h), a, atol=1e-6)


def test_bobbing_stays_within_three_degrees_and_one_centimetre_at_half_to_1_5_hz() -> None:
    settings = WaveSettings()
    bobbing = make_bobbing(settings, np.random.default_rng(3))
    value, _, _ = bobbing.evaluate(np.arange(0.0, 300.0, 0.01))
    assert np.all(np.abs(value[0]) <= math.radians(3.0) + 1e-12)
    assert np.all(np.abs(value[1]) <= math.radians(3.0) + 1e-12)
    assert np.all(np.abs(value[2]) <= 0.01 + 1e-12)
    # It does use most of the envelope, not a token wobble.
    assert np.max(np.abs(value[0])) > math.radians(2.0)
    assert np.all((bobbing.frequencies_hz >= 0.5) & (bobbing.frequencies_hz <= 1.5))


def test_the_heading_of_the_pose_is_the_planar_heading_despite_roll_and_pitch() -> None:
    model = _model(4)
    motion = model.evaluate(np.linspace(0.5, 11.5, 30))
    R = motion.R_map_base
    heading = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    expected = np.angle(np.exp(1j * motion.euler_rpy_rad[:, 2]))
    np.testing.assert_allclose(np.angle(np.exp(1j * (heading - expected))), 0.0, atol=1e-12)
