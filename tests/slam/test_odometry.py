"""slam.odometry: twist integration, the odometry extrinsic, and attitude from an IMU."""

from __future__ import annotations

import math

import gtsam
import numpy as np

from slam.odometry import (
    advance_odometry,
    base_velocity,
    covariance_twist_gtsam_from_ros,
    imu_attitude_map,
    odometry_between_factor,
    start_odometry,
)
from tags.types import ImuSample, OdometryMeasurement


def _twist(stamp_ns: int, linear: list[float], angular: list[float]) -> OdometryMeasurement:
    cov = np.diag([1e-4, 1e-4, 1e-4, 1e6, 1e6, 1e-3])
    return OdometryMeasurement(stamp_ns, gtsam.Pose3(), np.zeros((6, 6)),
                               np.array(linear, dtype=float), np.array(angular, dtype=float),
                               cov)


def test_a_constant_twist_integrates_to_the_arc_it_drives() -> None:
    delta = start_odometry(0)
    for i in range(101):  # 50 Hz for 2 s: v = 1 m/s, w = 0.5 rad/s
        delta = advance_odometry(delta, i * 20_000_000,
                                 _twist(i * 20_000_000, [1.0, 0, 0], [0, 0, 0.5]))
    # arc: yaw = w t, x = sin(w t) / w * v, y = (1 - cos(w t)) / w * v
    yaw = 0.5 * 2.0
    np.testing.assert_allclose(delta.T_start_now.translation(),
                               [math.sin(yaw) / 0.5, (1 - math.cos(yaw)) / 0.5, 0.0], atol=1e-9)
    assert abs(delta.T_start_now.rotation().yaw() - yaw) < 1e-9
    assert delta.messages == 101


def test_a_dropped_stream_is_not_extrapolated_past_the_hold_limit() -> None:
    delta = advance_odometry(start_odometry(0), 0, _twist(0, [1.0, 0, 0], [0, 0, 0]))
    delta = advance_odometry(delta, 10_000_000_000)  # 10 s later, no message since
    assert float(delta.T_start_now.translation()[0]) <= 0.5 + 1e-9


def test_unmeasured_twist_components_are_capped_not_trusted() -> None:
    cov = covariance_twist_gtsam_from_ros(np.diag([1e-3, 1e-3, 1e-3, 1e6, 1e6, 3e-2]))
    # gtsam order (wx, wy, wz, vx, vy, vz)
    np.testing.assert_allclose(np.diag(cov), [1e3, 1e3, 3e-2, 1e-3, 1e-3, 1e-3])
    assert np.all(np.diag(covariance_twist_gtsam_from_ros(np.zeros(36))) > 0)


def test_a_sensor_on_a_lever_arm_spinning_in_place_gives_a_still_base() -> None:
    # child frame 1 m ahead of base_link, yawed 90 deg: spinning at w about z moves it
    # sideways at w * 1 m; the base does not translate
    T_base_odom = gtsam.Pose3(gtsam.Rot3.Yaw(math.pi / 2), np.array([1.0, 0.0, 0.0]))
    w = 0.7
    # the child's own velocity, expressed in child axes: base-frame (0, w, 0) -> child (w, 0, 0)
    v_base, _ = base_velocity(np.array([0.0, 0.0, w]), np.array([w, 0.0, 0.0]),
                              np.eye(6) * 1e-4, T_base_odom)
    np.testing.assert_allclose(v_base, 0.0, atol=1e-12)


def test_the_between_factor_moves_child_frame_motion_into_base_link() -> None:
    T_base_odom = gtsam.Pose3(gtsam.Rot3.Yaw(math.pi / 2), np.array([0.0, 0.0, 0.0]))
    delta = start_odometry(0)
    for i in range(51):  # the child drives +x at 1 m/s for 1 s: base_link drives +y
        delta = advance_odometry(delta, i * 20_000_000,
                                 _twist(i * 20_000_000, [1.0, 0, 0], [0, 0, 0]))
    factor = odometry_between_factor(gtsam.symbol("x", 0), gtsam.symbol("x", 1), delta,
                                     T_base_odom)
    np.testing.assert_allclose(factor.measured().translation(), [0.0, 1.0, 0.0], atol=1e-9)


def test_imu_attitude_becomes_base_attitude_through_the_extrinsic() -> None:
    R_world_base = gtsam.Rot3.Ypr(0.4, 0.1, -0.05)
    R_base_imu = gtsam.Rot3.Roll(math.pi)  # an IMU mounted upside down
    q = (R_world_base * R_base_imu).toQuaternion()
    sample = ImuSample(0, np.zeros(3), np.zeros(3), np.array([q.x(), q.y(), q.z(), q.w()]),
                       np.diag([1e-4, 1e-4, 4e-4]))
    result = imu_attitude_map(sample, np.asarray(R_base_imu.matrix()))
    assert result is not None
    np.testing.assert_allclose(result[0], R_world_base.matrix(), atol=1e-12)
    assert imu_attitude_map(ImuSample(0, np.zeros(3), np.zeros(3)), np.eye(3)) is None
