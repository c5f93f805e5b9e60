"""Baselines the factor graph must beat on the same data.

`pnp`: raw per-frame multi-tag PnP, camera -> base. `ekf`: a conventional 15-state
error-state EKF propagated by the IMU and corrected by those PnP poses, with an optional
median filter on them and the outlier gate off by default, as the thesis and
robot_localization do.
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from collections.abc import Sequence

import gtsam
import numpy as np

from slam.config import EstimatorConfig
from slam.ekf_math import (
    ekf_predict,
    ekf_update_body_velocity,
    ekf_update_orientation,
    ekf_update_pose,
    ekf_update_position,
    exp_so3,
)
from slam.factors import pnp_base_pose, tilt_from_specific_force
from slam.health import EstimatorHistory, RejectReason, UpdateReport, reasons_tuple
from slam.odometry import (
    base_velocity,
    blind_start_pose,
    covariance_twist_gtsam_from_ros,
    gps_position_map,
    imu_attitude_map,
)
from slam.trajectory import Trajectory
from tags.frames import GRAVITY_MPS2
from tags.types import (
    FloatArray,
    GpsFix,
    ImuSample,
    Mat3,
    OdometryMeasurement,
    Pose3,
    StateEstimate,
    TagObservation,
    TruthPose,
)

__all__ = ["EkfEstimator", "PnpEstimator"]

_GRAVITY_MAP = np.array([0.0, 0.0, -GRAVITY_MPS2])
# PnP pose noise the EKF assumes (multi-tag PnP on synthetic 0.5 px corners: ~1 cm), m, rad.
_PNP_SIGMA_M = 0.01
_PNP_SIGMA_RAD = 0.01


def _unknown_counts(observations: Sequence[TagObservation],
                    config: EstimatorConfig) -> Counter[RejectReason]:
    counts: Counter[RejectReason] = Counter()
    unknown = sum(o.tag_id not in config.layout for o in observations)
    if unknown:
        counts[RejectReason.UNKNOWN_TAG] = unknown
    return counts


class PnpEstimator:
    """Raw per-frame multi-tag PnP; no memory, no gating (implements slam.Estimator)."""

    def __init__(self, config: EstimatorConfig) -> None:
        self._config = config
        self._stamps: list[int] = []
        self._poses: list[Pose3] = []
        self._history = EstimatorHistory()

    def add_imu(self, sample: ImuSample) -> None:
        """Ignore IMU samples."""

    def add_gps(self, fix: GpsFix) -> None:
        """Ignore GNSS fixes."""

    def add_odometry(self, measurement: OdometryMeasurement) -> None:
        """Ignore odometry."""

    def add_truth(self, truth: TruthPose) -> None:
        """Ignore truth."""

    @property
    def history(self) -> EstimatorHistory:
        """Per-frame update records."""
        return self._history

    def add_tags(self, stamp_ns: int, observations: Sequence[TagObservation]) -> UpdateReport:
        """Solve the frame's multi-tag PnP and output it as the base pose."""
        start = time.perf_counter()
        cpu_start = time.process_time()
        solved = pnp_base_pose(list(observations), self._config, require_unambiguous=False)
        rejected = _unknown_counts(observations, self._config)
        estimate = None
        accepted = 0
        if solved is not None:
            T_map_base, _ = solved
            self._stamps.append(stamp_ns)
            self._poses.append(T_map_base)
            accepted = len(observations) - sum(rejected.values())
            estimate = StateEstimate(stamp_ns, T_map_base, np.zeros(3), np.zeros(3))
        report = UpdateReport(stamp_ns, (time.perf_counter() - start) * 1e3, accepted,
                              reasons_tuple(rejected), lost=solved is None, estimate=estimate,
                              update_cpu_ms=(time.process_time() - cpu_start) * 1e3)
        self._history.append(report)
        return report

    def latest(self) -> StateEstimate | None:
        """Return the last PnP pose."""
        if not self._poses:
            return None
        return StateEstimate(self._stamps[-1], self._poses[-1], np.zeros(3), np.zeros(3))

    def finish(self) -> Trajectory:
        """Return every frame's PnP pose."""
        return Trajectory.from_poses(self._stamps, self._poses)


class EkfEstimator:
    """IMU-propagated 15-state EKF corrected by per-frame PnP (implements slam.Estimator)."""

    def __init__(self, config: EstimatorConfig) -> None:
        self._config = config
        noise = config.rig.imu
        self._q = np.array([noise.accel_noise_density**2, noise.gyro_noise_density**2,
                            noise.accel_random_walk**2, noise.gyro_random_walk**2])
        self._R_base_imu = np.asarray(config.rig.T_base_imu.rotation().matrix())
        self._p = np.zeros(3)
        self._v = np.zeros(3)
        self._R = np.eye(3)
        self._ba = np.zeros(3)
        self._bg = np.zeros(3)
        self._P = np.eye(15)
        self._stamp_ns: int | None = None
        self._last_imu: ImuSample | None = None
        self._accel_recent: deque[FloatArray] = deque(maxlen=100)
        self._fixes: deque[GpsFix] = deque(maxlen=10)
        self._odometry_seen = False
        self._odometry_ns: int | None = None
        self._attitude: tuple[Mat3, Mat3] | None = None
        window = max(1, config.ekf_median_window)
        self._median: deque[tuple[FloatArray, Mat3]] = deque(maxlen=window)
        self._initialised = False
        self._last_accept_ns: int | None = None
        self._stamps: list[int] = []
        self._poses: list[Pose3] = []
        self._history = EstimatorHistory()

    @property
    def history(self) -> EstimatorHistory:
        """Per-frame update records."""
        return self._history

    def add_gps(self, fix: GpsFix) -> None:
        """Correct with a GNSS fix (ignored without `gps_origin`)."""
        origin = self._config.gps_origin
        if origin is None:
            return
        self._fixes.append(fix)
        if not self._initialised:
            return
        self._propagate_to(fix.stamp_ns)
        position, sigmas = gps_position_map(fix, origin, self._config.gps_sigma_m)
        if self._apply(ekf_update_position(self._P, self._p, position, sigmas)):
            self._last_accept_ns = fix.stamp_ns

    def add_odometry(self, measurement: OdometryMeasurement) -> None:
        """Correct with an odometry twist's linear velocity (base_link via T_base_odom).

        Without the IMU there is no gyro to turn the attitude: the odometry's own angular
        rate does (dead reckoning, R <- R Exp(w dt) since the previous message).
        """
        self._odometry_seen = True
        previous_ns, self._odometry_ns = self._odometry_ns, measurement.stamp_ns
        if not self._initialised:
            return
        self._propagate_to(measurement.stamp_ns)
        twist_cov = covariance_twist_gtsam_from_ros(measurement.twist_covariance_ros)
        v_base, cov = base_velocity(measurement.angular_radps, measurement.linear_mps,
                                    twist_cov, self._config.rig.T_base_odom)
        if not self._config.use_imu and previous_ns is not None:
            R_bc = np.asarray(self._config.rig.T_base_odom.rotation().matrix())
            dt_s = max(measurement.stamp_ns - previous_ns, 0) * 1e-9
            step = exp_so3(R_bc @ np.asarray(measurement.angular_radps) * dt_s)
            # the velocity turns with the body (constant body velocity), else the lag of a
            # fixed map velocity reads as an attitude error and holds the yaw back
            self._v = self._R @ step @ self._R.T @ self._v
            self._R = self._R @ step
            self._P[6:9, 6:9] += R_bc @ twist_cov[:3, :3] @ R_bc.T * dt_s**2
        if self._apply(ekf_update_body_velocity(self._P, self._v, self._R, v_base, cov)):
            self._last_accept_ns = measurement.stamp_ns

    def add_truth(self, truth: TruthPose) -> None:
        """Ignore truth."""

    def add_imu(self, sample: ImuSample) -> None:
        """Propagate by one IMU sample (zero-order hold of the previous one)."""
        if not self._config.use_imu:
            return
        if not self._initialised:
            self._accel_recent.append(np.asarray(sample.accel_mps2, dtype=float))
        else:
            self._propagate_to(sample.stamp_ns)
        self._last_imu = sample
        if self._config.fuse_imu_orientation:
            self._attitude = imu_attitude_map(sample, self._R_base_imu)
            if self._initialised and self._attitude is not None:
                self._apply(ekf_update_orientation(self._P, self._R, *self._attitude))

    def _apply(self, update: tuple[FloatArray | None, FloatArray, float]) -> bool:
        """Apply an error-state correction (None: gated out); return whether it was."""
        dx, P, _ = update
        if dx is None:
            return False
        self._p = self._p + dx[0:3]
        self._v = self._v + dx[3:6]
        self._R = self._R @ exp_so3(dx[6:9])
        if self._config.use_imu:
            self._ba = self._ba + dx[9:12]
            self._bg = self._bg + dx[12:15]
        self._P = P
        return True

    def _propagate_to(self, stamp_ns: int) -> None:
        if self._stamp_ns is None or stamp_ns <= self._stamp_ns:
            return
        dt_s = (stamp_ns - self._stamp_ns) * 1e-9
        if self._last_imu is not None and self._config.use_imu:
            accel = self._R_base_imu @ np.asarray(self._last_imu.accel_mps2, dtype=float)
            gyro = self._R_base_imu @ np.asarray(self._last_imu.gyro_radps, dtype=float)
            self._p, self._v, self._R, self._P = ekf_predict(
                self._p, self._v, self._R, self._P, accel, gyro, self._ba, self._bg, dt_s,
                self._q)
        else:
            # Camera-only: constant velocity with a random-walk velocity.
            self._p = self._p + self._v * dt_s
            F = np.eye(15)
            F[0:3, 3:6] = np.eye(3) * dt_s
            self._P = F @ self._P @ F.T
            self._P[3:6, 3:6] += np.eye(3) * self._config.random_walk_sigma_mps**2 * dt_s
            if not self._odometry_seen:  # else the odometry's own rate turns the attitude
                self._P[6:9, 6:9] += np.eye(3) * self._config.random_walk_sigma_radps**2 * dt_s
        self._stamp_ns = stamp_ns

    def add_tags(self, stamp_ns: int, observations: Sequence[TagObservation]) -> UpdateReport:
        """Propagate to the frame and correct with its multi-tag PnP pose."""
        start = time.perf_counter()
        cpu_start = time.process_time()
        config = self._config
        rejected = _unknown_counts(observations, config)
        solved = pnp_base_pose(list(observations), config, require_unambiguous=False)
        accepted = 0
        innovation = float("nan")
        if not self._initialised:
            pose_only = bool(observations) and not any(o.corners_measured
                                                       for o in observations)
            limit_px = config.init_max_rms_px * (4.0 if pose_only else 1.0)
            if solved is not None and solved[1] <= limit_px:
                self._initialise(stamp_ns, solved[0])
                accepted = len(observations) - sum(rejected.values())
            elif config.initialise_without_tags and (self._last_imu is not None
                                                     or self._fixes or self._odometry_seen):
                self._initialise_blind(stamp_ns)
        else:
            self._propagate_to(stamp_ns)
            if solved is not None:
                accepted, innovation = self._correct(solved[0], len(observations),
                                                     rejected)
        if accepted:
            self._last_accept_ns = stamp_ns
        lost = self._lost_at(stamp_ns)
        estimate = None
        if self._initialised:
            T = gtsam.Pose3(gtsam.Rot3(self._R), self._p)
            self._stamps.append(stamp_ns)
            self._poses.append(T)
            estimate = StateEstimate(stamp_ns, T, self._v.copy(), self._body_rate(),
                                     self._pose_covariance(), lost)
        report = UpdateReport(
            stamp_ns, (time.perf_counter() - start) * 1e3, accepted, reasons_tuple(rejected),
            0, innovation, innovation, lost,
            np.diag(estimate.covariance).copy() if estimate else np.full(6, np.nan), estimate,
            (time.process_time() - cpu_start) * 1e3)
        self._history.append(report)
        return report

    def _initialise(self, stamp_ns: int, T_map_base: Pose3) -> None:
        R = np.asarray(T_map_base.rotation().matrix())
        if self._config.use_imu and self._accel_recent:
            roll, pitch = tilt_from_specific_force(
                self._R_base_imu @ np.mean(np.array(self._accel_recent), axis=0))
            R = np.asarray(gtsam.Rot3.Ypr(T_map_base.rotation().yaw(), pitch, roll).matrix())
        self._R = R
        self._p = np.asarray(T_map_base.translation(), dtype=float)
        self._P = np.diag([0.01] * 3 + [0.25] * 3 + [0.01] * 3 + [0.01] * 3 + [1e-4] * 3)
        self._stamp_ns = stamp_ns
        self._initialised = True

    def _initialise_blind(self, stamp_ns: int) -> None:
        # No tag defines map: the IMU's attitude (or gravity) and the first fix do.
        accel = self._R_base_imu @ np.mean(np.array(self._accel_recent), axis=0) \
            if self._accel_recent else None
        T = blind_start_pose(stamp_ns, self._fixes, accel, self._attitude, self._config)
        self._R = np.asarray(T.rotation().matrix())
        self._p = np.asarray(T.translation(), dtype=float)
        self._P = np.diag([0.01] * 3 + [0.25] * 3 + [0.01] * 3 + [0.01] * 3 + [1e-4] * 3)
        self._stamp_ns = stamp_ns
        self._initialised = True
        self._last_accept_ns = stamp_ns

    def _correct(self, T_map_base: Pose3, n_obs: int,
                 rejected: Counter[RejectReason]) -> tuple[int, float]:
        config = self._config
        self._median.append((np.asarray(T_map_base.translation(), dtype=float),
                             np.asarray(T_map_base.rotation().matrix())))
        p_meas, R_meas = self._median_pose()
        dx, P, d2 = ekf_update_pose(self._P, self._p, self._R, p_meas, R_meas, _PNP_SIGMA_M,
                                    _PNP_SIGMA_RAD, config.ekf_gate)
        if dx is None:
            rejected[RejectReason.MAHALANOBIS] += n_obs - sum(rejected.values())
            return 0, float(np.sqrt(d2))
        self._p = self._p + dx[0:3]
        self._v = self._v + dx[3:6]
        self._R = self._R @ exp_so3(dx[6:9])
        if config.use_imu:
            self._ba = self._ba + dx[9:12]
            self._bg = self._bg + dx[12:15]
        self._P = P
        return n_obs - sum(rejected.values()), float(np.sqrt(d2))

    def _median_pose(self) -> tuple[FloatArray, Mat3]:
        # Component-wise median of recent positions; the orientation of the sample whose
        # position is closest to that median (a rotation has no component-wise median).
        if len(self._median) == 1:
            return self._median[0]
        positions = np.array([p for p, _ in self._median])
        median = np.median(positions, axis=0)
        closest = int(np.argmin(np.linalg.norm(positions - median, axis=1)))
        return median, self._median[closest][1]

    def latest(self) -> StateEstimate | None:
        """Return the current (IMU-propagated) state, flagged lost when it is."""
        if not self._initialised or self._stamp_ns is None:
            return None
        return StateEstimate(self._stamp_ns, gtsam.Pose3(gtsam.Rot3(self._R), self._p),
                             self._v.copy(), self._body_rate(), self._pose_covariance(),
                             self._lost_at(self._stamp_ns))

    def _pose_covariance(self) -> FloatArray:
        # The 6x6 (rot, trans) block of the 15-state covariance, gtsam's tangent order.
        idx = [6, 7, 8, 0, 1, 2]
        return np.asarray(self._P[np.ix_(idx, idx)], dtype=float)

    def _lost_at(self, stamp_ns: int) -> bool:
        # Lost when no PnP was accepted for lost_after_s, or when dead reckoning has
        # grown the position sigma past lost_position_sigma_m (whichever comes first).
        if self._last_accept_ns is None:
            return True
        sigma_m = math.sqrt(float(np.max(np.diag(self._P)[0:3])))
        return ((stamp_ns - self._last_accept_ns) * 1e-9 > self._config.lost_after_s
                or sigma_m > self._config.lost_position_sigma_m)

    def _body_rate(self) -> FloatArray:
        if self._last_imu is None or not self._config.use_imu:
            return np.zeros(3)
        gyro = self._R_base_imu @ np.asarray(self._last_imu.gyro_radps, dtype=float)
        return np.asarray(gyro - self._bg, dtype=float)

    def finish(self) -> Trajectory:
        """Return the per-frame corrected estimates."""
        return Trajectory.from_poses(self._stamps, self._poses)
