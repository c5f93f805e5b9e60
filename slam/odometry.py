"""Odometry, GNSS and IMU-attitude factors, and the pose a run starts from without tags.

Plain functions: the estimators (slam.graph, slam.baselines) hold the state and call them.
An odometry source (wheel odometry, VIO) reports a twist in its child frame; between two
keyframes the twists are integrated (zero-order hold) into one relative pose, which
enters the graph as a `BetweenFactorPose3` with the integrated message covariance.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

from slam.config import EstimatorConfig, GpsOrigin
from slam.factors import map_position_from_geodetic, tilt_from_specific_force
from tags.types import FloatArray, GpsFix, ImuSample, Mat3, OdometryMeasurement, Pose3, Vec3

__all__ = [
    "OdometryDelta",
    "advance_odometry",
    "aiding_factors",
    "base_velocity",
    "blind_start_pose",
    "covariance_twist_gtsam_from_ros",
    "gps_factor",
    "gps_position_map",
    "imu_attitude_map",
    "initial_pose_without_tags",
    "low_pass",
    "odometry_between_factor",
    "odometry_velocity_factor",
    "orientation_prior_factor",
    "start_odometry",
]

# A ROS variance this large means "this component is not measured" (robot_localization
# and most drivers use 1e6 or more); it is capped so the whitened system stays sane.
_UNMEASURED_VARIANCE = 1.0e3
# Twist noise for messages whose covariance is all zeros (unknown): m/s and rad/s.
_DEFAULT_TWIST_SIGMA = np.array([0.05] * 3 + [0.1] * 3)
# Longest hold of one twist message before it is no longer believed, s.
_MAX_HOLD_S = 0.5


@dataclass(frozen=True)
class OdometryDelta:
    """Odometry integrated since the last keyframe, in the odometry's child frame.

    Attributes:
        T_start_now: pose of the child frame now in the child frame at the keyframe.
        sigmas: 6 standard deviations, gtsam order (rotation, translation), rad and m.
        stamp_ns: time integrated up to, ns.
        twist: the latest message's (angular, linear) twist, held until the next one.
        twist_covariance: its 6x6 covariance, gtsam order.
        twist_stamp_ns: the latest message's stamp, ns.
        messages: messages integrated since the keyframe.
    """

    T_start_now: Pose3
    sigmas: FloatArray
    stamp_ns: int
    twist: FloatArray
    twist_covariance: FloatArray
    twist_stamp_ns: int
    messages: int = 0


def covariance_twist_gtsam_from_ros(covariance_ros: FloatArray) -> FloatArray:
    """Reorder a ROS twist covariance (vx vy vz wx wy wz) to gtsam's (w, v) order.

    All zeros (ROS's "unknown") becomes a default; variances marking an unmeasured
    component are capped (see `_UNMEASURED_VARIANCE`).

    Args:
        covariance_ros: 6x6 (or 36 values), ROS order, child frame.

    Returns:
        6x6 covariance, gtsam order, (rad/s)^2 and (m/s)^2.
    """
    cov = np.asarray(covariance_ros, dtype=float).reshape(6, 6)
    if not np.any(cov) or not np.all(np.isfinite(cov)):
        return np.diag(np.roll(_DEFAULT_TWIST_SIGMA, 3) ** 2)
    order = [3, 4, 5, 0, 1, 2]
    out = cov[np.ix_(order, order)].copy()
    unmeasured = np.diag(out) >= _UNMEASURED_VARIANCE
    out[unmeasured, :] = 0.0
    out[:, unmeasured] = 0.0
    out[unmeasured, unmeasured] = _UNMEASURED_VARIANCE
    return out


def start_odometry(stamp_ns: int, previous: OdometryDelta | None = None) -> OdometryDelta:
    """Return an empty delta starting at a keyframe, keeping the held twist if any."""
    if previous is None:
        return OdometryDelta(gtsam.Pose3(), np.zeros(6), stamp_ns, np.zeros(6),
                             np.zeros((6, 6)), -1)
    return OdometryDelta(gtsam.Pose3(), np.zeros(6), stamp_ns, previous.twist,
                         previous.twist_covariance, previous.twist_stamp_ns)


def advance_odometry(delta: OdometryDelta, stamp_ns: int,
                     measurement: OdometryMeasurement | None = None) -> OdometryDelta:
    """Integrate the held twist up to `stamp_ns`, then hold `measurement`'s twist if given.

    The step is T <- T Exp(xi dt) with xi = (w, v); the sigmas add sigma_xi dt per step:
    wheel-slip and scale errors persist from message to message, so within a keyframe
    interval they are taken as fully correlated (summing variances instead made the
    skid-steer yaw rate of robot_localization's test2 overrule the IMU: 0.58 m off at
    the end instead of 0.1 m). Cross terms are dropped over a keyframe's ~0.1 s.

    Args:
        delta: the running delta.
        stamp_ns: integrate up to here, ns (earlier stamps integrate nothing).
        measurement: the odometry message arriving at `stamp_ns`, or None.

    Returns:
        The advanced delta.
    """
    T, sigmas, messages = delta.T_start_now, delta.sigmas, delta.messages
    # The held twist covers [its stamp, its stamp + _MAX_HOLD_S] (a dropped stream is
    # not extrapolated for ever).
    start_ns = max(delta.stamp_ns, delta.twist_stamp_ns)
    end_ns = min(stamp_ns, delta.twist_stamp_ns + int(_MAX_HOLD_S * 1e9))
    if delta.twist_stamp_ns >= 0 and end_ns > start_ns:
        dt_s = (end_ns - start_ns) * 1e-9
        T = T.compose(gtsam.Pose3.Expmap(delta.twist * dt_s))
        sigmas = sigmas + np.sqrt(np.diag(delta.twist_covariance)) * dt_s
    twist, twist_cov, twist_stamp = delta.twist, delta.twist_covariance, delta.twist_stamp_ns
    if measurement is not None:
        twist = np.concatenate([measurement.angular_radps, measurement.linear_mps])
        twist_cov = covariance_twist_gtsam_from_ros(measurement.twist_covariance_ros)
        twist_stamp = measurement.stamp_ns
        messages += 1
    return OdometryDelta(T, sigmas, max(stamp_ns, delta.stamp_ns), twist, twist_cov,
                         twist_stamp, messages)


def odometry_between_factor(key_from: int, key_to: int, delta: OdometryDelta,
                            T_base_odom: Pose3) -> Any | None:
    """Return the BetweenFactorPose3 of base_link for an integrated delta (None if empty).

    The child-frame motion D_c becomes base_link motion D_b = T_bc D_c T_bc^-1, and its
    covariance Ad(T_bc) Sigma Ad(T_bc)^T.

    Args:
        key_from, key_to: the two keyframes' pose keys.
        delta: odometry integrated between them.
        T_base_odom: odometry child frame in base_link (boat.yaml `T_base_odom`).
    """
    if delta.messages == 0 and not np.any(delta.sigmas):
        return None
    T_bc = T_base_odom
    D_base = T_bc.compose(delta.T_start_now).compose(T_bc.inverse())
    adjoint = np.asarray(T_bc.AdjointMap())
    cov = adjoint @ np.diag(delta.sigmas**2) @ adjoint.T
    # Diagonal: the per-axis variances are what the messages state; the floor keeps a
    # standing-still delta (zero variance from zero dt) from pinning the keyframes.
    sigmas = np.sqrt(np.maximum(np.diag(cov), 1e-10))
    return gtsam.BetweenFactorPose3(key_from, key_to, D_base,
                                    gtsam.noiseModel.Diagonal.Sigmas(sigmas))


def base_velocity(angular_radps: FloatArray, linear_mps: FloatArray,
                  twist_covariance: FloatArray, T_base_odom: Pose3) -> tuple[Vec3, Mat3]:
    """Return base_link's velocity (base axes) and its covariance from a child-frame twist.

    A rigid offset adds w x r: v_base = R_bc v_c - w_b x t_bc, with w_b = R_bc w_c.

    Args:
        angular_radps, linear_mps: the twist in the odometry child frame.
        twist_covariance: its 6x6 covariance, gtsam order (see
            `covariance_twist_gtsam_from_ros`).
        T_base_odom: odometry child frame in base_link.
    """
    R_bc = np.asarray(T_base_odom.rotation().matrix())
    w_base = R_bc @ np.asarray(angular_radps, dtype=float)
    v_base = R_bc @ np.asarray(linear_mps, dtype=float) - \
        np.cross(w_base, np.asarray(T_base_odom.translation(), dtype=float))
    cov = R_bc @ np.asarray(twist_covariance, dtype=float)[3:, 3:] @ R_bc.T
    return v_base, cov


def odometry_velocity_factor(key_velocity: int, R_map_base: Mat3, delta: OdometryDelta,
                             T_base_odom: Pose3) -> Any | None:
    """Return a prior on a keyframe's map velocity from the held odometry twist.

    v_map = R_map_base v_base, covariance R Sigma R^T, with the keyframe's attitude
    (from the IMU prediction) taken as known: over one keyframe the attitude error is
    far below the twist's. Unmeasured axes (capped variance) stay effectively free.

    Args:
        key_velocity: the keyframe's velocity key (V).
        R_map_base: the keyframe's attitude.
        delta: the odometry state (its held twist is used); None result if it has none.
        T_base_odom: odometry child frame in base_link.
    """
    if delta.twist_stamp_ns < 0 or (delta.stamp_ns - delta.twist_stamp_ns) * 1e-9 > _MAX_HOLD_S:
        return None
    v_base, cov_base = base_velocity(delta.twist[:3], delta.twist[3:], delta.twist_covariance,
                                     T_base_odom)
    R = np.asarray(R_map_base, dtype=float)
    cov_map = R @ cov_base @ R.T + np.eye(3) * 1e-8
    return gtsam.PriorFactorVector(key_velocity, R @ v_base,
                                   gtsam.noiseModel.Gaussian.Covariance(cov_map))


def imu_attitude_map(sample: ImuSample, R_base_imu: Mat3) -> tuple[Mat3, Mat3] | None:
    """Return R_map_base from an IMU's own orientation and its covariance in base axes.

    The driver's world (gravity-aligned) is taken as map: use only on runs without tags,
    whose map the IMU and the start position define.

    Returns:
        (R_map_base, 3x3 covariance, body tangent), or None when the sample has none.
    """
    if sample.orientation_xyzw is None or sample.orientation_covariance_rad2 is None:
        return None
    x, y, z, w = (float(v) for v in sample.orientation_xyzw)
    R_world_imu = np.asarray(gtsam.Rot3.Quaternion(w, x, y, z).matrix())
    R_map_base = R_world_imu @ R_base_imu.T
    # world-axis perturbations -> body tangent: Sigma_b = R^T Sigma_w R
    cov_world = np.asarray(sample.orientation_covariance_rad2, dtype=float)
    cov_body = R_map_base.T @ cov_world @ R_map_base
    return R_map_base, cov_body


def orientation_prior_factor(key: int, R_map_base: Mat3, covariance_body: Mat3) -> Any:
    """Return an attitude prior on a pose key (translation left free).

    Args:
        key: the pose key.
        R_map_base: measured attitude.
        covariance_body: its 3x3 covariance in the body tangent, rad^2.
    """
    sigmas = np.sqrt(np.maximum(np.diag(covariance_body), 1e-8))
    return gtsam.PoseRotationPrior3D(key, gtsam.Rot3(R_map_base),
                                     gtsam.noiseModel.Diagonal.Sigmas(sigmas))


def gps_position_map(fix: GpsFix, origin: GpsOrigin,
                     default_sigma_m: float) -> tuple[Vec3, Vec3]:
    """Return a fix's position in map and its per-axis sigmas (m).

    Args:
        fix: the GNSS fix.
        origin: map's origin on the earth.
        default_sigma_m: sigma when the fix carries no covariance, m.
    """
    position = map_position_from_geodetic(fix.latitude_deg, fix.longitude_deg,
                                          fix.altitude_m, origin)
    diag = np.diag(np.asarray(fix.position_covariance_m2, dtype=float))
    sigmas = np.sqrt(diag) if np.all(np.isfinite(diag)) and np.all(diag > 0) \
        else np.full(3, default_sigma_m)
    return position, np.maximum(sigmas, 1e-3)


def gps_factor(key: int, position_m: FloatArray, sigmas_m: FloatArray) -> Any:
    """Return a GPSFactor on a pose key from a fix's `gps_position_map` position and sigmas."""
    return gtsam.GPSFactor(key, position_m, gtsam.noiseModel.Diagonal.Sigmas(sigmas_m))


def initial_pose_without_tags(accel_mean_base: FloatArray | None,
                              R_map_base: Mat3 | None,
                              position_map: Vec3 | None) -> Pose3:
    """Return the pose a run without tags starts from.

    Attitude from the IMU's own orientation when given, else roll and pitch from the
    specific force with yaw 0; position from the first GNSS fix, else the map origin.

    Args:
        accel_mean_base: mean specific force at rest in base_link, m/s^2 (or None).
        R_map_base: the IMU's attitude (see `imu_attitude_map`), or None.
        position_map: the first fix's position in map, m, or None.
    """
    if R_map_base is not None:
        rotation = gtsam.Rot3(R_map_base)
    elif accel_mean_base is not None:
        roll, pitch = tilt_from_specific_force(accel_mean_base)
        rotation = gtsam.Rot3.Ypr(0.0, pitch, roll)
    else:
        rotation = gtsam.Rot3()
    position = np.zeros(3) if position_map is None else np.asarray(position_map, dtype=float)
    return gtsam.Pose3(rotation, position)


def blind_start_pose(stamp_ns: int, fixes: deque[GpsFix], accel_mean_base: FloatArray | None,
                     attitude: tuple[Mat3, Mat3] | None, config: EstimatorConfig) -> Pose3:
    """Return the first keyframe's pose when no tag defines map (see `initial_pose_without_tags`).

    Args:
        stamp_ns: the keyframe time, ns.
        fixes: queued GNSS fixes (one within 0.1 s sets the position; not consumed).
        accel_mean_base: mean specific force so far in base_link, m/s^2, or None.
        attitude: the latest IMU attitude (R_map_base, covariance), or None.
        config: for the GPS origin and default sigma.
    """
    origin = config.gps_origin
    fix = next((f for f in fixes if abs(f.stamp_ns - stamp_ns) <= 100_000_000), None)
    position = None if fix is None or origin is None else \
        gps_position_map(fix, origin, config.gps_sigma_m)[0]
    return initial_pose_without_tags(accel_mean_base,
                                     None if attitude is None else attitude[0], position)


def aiding_factors(key_previous: int | None, key: int, stamp_ns: int,
                   odometry: OdometryDelta | None, attitude: tuple[Mat3, Mat3] | None,
                   fixes: deque[GpsFix], config: EstimatorConfig,
                   velocity: tuple[int, Mat3] | None = None,
                   ) -> tuple[list[Any], OdometryDelta | None, bool]:
    """Return a keyframe's odometry, attitude and GNSS factors.

    Odometry enters as a velocity prior on V when the graph has velocity keys (with the
    IMU), else as a BetweenFactorPose3 of the integrated twist. The velocity form keeps
    a skid-steer's poor yaw rate out: integrating it into the relative pose turned each
    keyframe's translation by the yaw-rate error (0.58 m off robot_localization's
    test2 after 61 s, against 0.002 m for the velocity form in the EKF).
    Fixes within 0.1 s of the keyframe become GPSFactors; older ones are dropped from
    `fixes` (consumed in place).

    Args:
        key_previous: the previous keyframe's pose key (None at the first keyframe).
        key: this keyframe's pose key.
        stamp_ns: this keyframe's time, ns.
        odometry: odometry integrated since the previous keyframe, or None.
        attitude: the latest IMU attitude (R_map_base, covariance), or None.
        fixes: queued GNSS fixes.
        config: T_base_odom, the GPS origin and sigma.
        velocity: (velocity key, predicted R_map_base) for the velocity form, or None.

    Returns:
        (factors, the odometry delta restarted at this keyframe, whether odometry or a
        GNSS fix within `seen_max_gps_sigma_m` constrained the keyframe).
    """
    factors: list[Any] = []
    aided = False
    if odometry is not None:
        odometry = advance_odometry(odometry, stamp_ns)
        if velocity is not None:
            factor = odometry_velocity_factor(velocity[0], velocity[1], odometry,
                                              config.rig.T_base_odom)
        elif key_previous is not None:
            factor = odometry_between_factor(key_previous, key, odometry,
                                             config.rig.T_base_odom)
        else:
            factor = None
        if factor is not None:
            factors.append(factor)
            aided = True
        odometry = start_odometry(stamp_ns, odometry)
    if attitude is not None:
        factors.append(orientation_prior_factor(key, *attitude))
    while fixes and config.gps_origin is not None:
        fix = fixes.popleft()
        if abs(fix.stamp_ns - stamp_ns) <= 100_000_000:
            position, sigmas = gps_position_map(fix, config.gps_origin, config.gps_sigma_m)
            factors.append(gps_factor(key, position, sigmas))
            aided = aided or float(np.max(sigmas[:2])) <= config.seen_max_gps_sigma_m
    return factors, odometry, aided


def low_pass(filtered: FloatArray | None, value: FloatArray, dt_s: float,
             tau_s: float) -> FloatArray:
    """Return a first-order low-pass filter's next value (the value itself at first).

    x_f += dt / (tau + dt) (x - x_f)
    """
    if filtered is None:
        return value
    return filtered + dt_s / (tau_s + dt_s) * (value - filtered)
