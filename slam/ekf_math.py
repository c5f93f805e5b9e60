"""The error-state EKF's algebra: prediction and the measurement updates, as plain functions.

The state is (p, v, R) in map with biases; the error state is
[dp (3), dv (3), dtheta (3, body), dba (3), dbg (3)], P its 15x15 covariance.
`slam.baselines.EkfEstimator` holds the state and calls these.
"""

from __future__ import annotations

import gtsam
import numpy as np

from tags.frames import GRAVITY_MPS2
from tags.types import FloatArray, Mat3

__all__ = ["ekf_predict", "ekf_update", "ekf_update_body_velocity", "ekf_update_orientation",
           "ekf_update_pose", "ekf_update_position", "exp_so3", "log_so3", "skew"]

_GRAVITY_MAP = np.array([0.0, 0.0, -GRAVITY_MPS2])


def skew(v: FloatArray) -> Mat3:
    """Return the cross-product matrix [v]x."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def exp_so3(phi: FloatArray) -> Mat3:
    """Return exp([phi]x) (gtsam's Rot3 exponential map)."""
    return np.asarray(gtsam.Rot3.Expmap(np.asarray(phi, dtype=float)).matrix())


def log_so3(R: Mat3) -> FloatArray:
    """Return the rotation vector of R (gtsam's Rot3 logarithm map)."""
    return np.asarray(gtsam.Rot3.Logmap(gtsam.Rot3(R)), dtype=float)


def ekf_predict(p: FloatArray, v: FloatArray, R: Mat3, P: FloatArray, accel: FloatArray,
                gyro: FloatArray, bias_a: FloatArray, bias_g: FloatArray, dt_s: float,
                q: FloatArray) -> tuple[FloatArray, FloatArray, Mat3, FloatArray]:
    """Propagate the nominal state and the 15x15 error covariance by one IMU sample.

    Error state (dp, dv, dtheta_body, dba, dbg); gravity along -z of map.

    Args:
        p, v: position, velocity in map (m, m/s); R: R_map_base.
        P: 15x15 covariance.
        accel, gyro: specific force (m/s^2) and rate (rad/s) in base_link.
        bias_a, bias_g: current bias estimates.
        dt_s: step, s.
        q: continuous noise (accel, gyro, accel walk, gyro walk) variances per second.

    Returns:
        (p, v, R, P) after the step.
    """
    f = accel - bias_a
    w = gyro - bias_g
    # a = R (f - ba) + g;  p += v dt + a dt^2 / 2;  v += a dt;  R = R Exp(w dt)
    a = R @ f + _GRAVITY_MAP
    p_next = p + v * dt_s + 0.5 * a * dt_s**2
    v_next = v + a * dt_s
    R_next = R @ exp_so3(w * dt_s)
    A = np.zeros((15, 15))
    A[0:3, 3:6] = np.eye(3)
    A[3:6, 6:9] = -R @ skew(f)
    A[3:6, 9:12] = -R
    A[6:9, 6:9] = -skew(w)
    A[6:9, 12:15] = -np.eye(3)
    F = np.eye(15) + A * dt_s
    Q = np.zeros((15, 15))
    Q[3:6, 3:6] = np.eye(3) * q[0] * dt_s
    Q[6:9, 6:9] = np.eye(3) * q[1] * dt_s
    Q[9:12, 9:12] = np.eye(3) * q[2] * dt_s
    Q[12:15, 12:15] = np.eye(3) * q[3] * dt_s
    return p_next, v_next, R_next, F @ P @ F.T + Q


def ekf_update_pose(P: FloatArray, p: FloatArray, R: Mat3, p_meas: FloatArray, R_meas: Mat3,
                    sigma_m: float, sigma_rad: float,
                    gate: float | None) -> tuple[FloatArray | None, FloatArray, float]:
    """Return the error-state correction for a pose measurement, its covariance, and d^2.

    The correction is None when the gate rejects the measurement.
    """
    # r = [p_meas - p; Log(R^T R_meas)],  H = [[I 0 0 0 0], [0 0 I 0 0]]
    r = np.concatenate([p_meas - p, log_so3(R.T @ R_meas)])
    H = np.zeros((6, 15))
    H[0:3, 0:3] = np.eye(3)
    H[3:6, 6:9] = np.eye(3)
    Rn = np.diag([sigma_m**2] * 3 + [sigma_rad**2] * 3)
    return ekf_update(P, r, H, Rn, gate)


def ekf_update(P: FloatArray, r: FloatArray, H: FloatArray, noise: FloatArray,
               gate: float | None) -> tuple[FloatArray | None, FloatArray, float]:
    """Return the error-state correction for a linearised measurement, its covariance, d^2.

    Args:
        P: 15x15 error covariance.
        r: residual z - h(x).
        H: Jacobian of h in the error state (rows of r x 15).
        noise: measurement covariance.
        gate: chi-square gate on d^2 (None: off).

    Returns:
        (dx or None when gated out, P after the update, d^2).
    """
    S = H @ P @ H.T + noise
    S_inv = np.linalg.inv(S)
    d2 = float(r @ S_inv @ r)
    if gate is not None and d2 > gate:
        return None, P, d2
    # K = P H^T S^-1;  dx = K r;  Joseph form P = (I - K H) P (I - K H)^T + K N K^T
    K = P @ H.T @ S_inv
    I_KH = np.eye(P.shape[0]) - K @ H
    P_next = I_KH @ P @ I_KH.T + K @ noise @ K.T
    return K @ r, 0.5 * (P_next + P_next.T), d2


def ekf_update_body_velocity(P: FloatArray, v: FloatArray, R: Mat3, v_base_meas: FloatArray,
                             covariance: FloatArray, gate: float | None = None
                             ) -> tuple[FloatArray | None, FloatArray, float]:
    """Correct with a base_link-frame velocity (wheel odometry, VIO twist).

    Only rows whose variance is finite and below 1e3 (ROS's "not measured") are used.

    Args:
        P: 15x15 covariance; v: map velocity, m/s; R: R_map_base.
        v_base_meas: measured velocity in base_link, m/s.
        covariance: its 3x3 covariance, (m/s)^2.
        gate: chi-square gate (None: off).
    """
    # h = R^T v;  with R <- R Exp(dtheta), v <- v + dv:  dh = R^T dv + [R^T v]x dtheta
    v_base = R.T @ v
    H = np.zeros((3, 15))
    H[:, 3:6] = R.T
    H[:, 6:9] = skew(v_base)
    used = np.isfinite(np.diag(covariance)) & (np.diag(covariance) < 1.0e3)
    if not np.any(used):
        return None, P, 0.0
    cov = np.asarray(covariance, dtype=float)[np.ix_(used, used)]
    return ekf_update(P, (v_base_meas - v_base)[used], H[used], cov, gate)


def ekf_update_orientation(P: FloatArray, R: Mat3, R_meas: Mat3, covariance_body: Mat3,
                           gate: float | None = None
                           ) -> tuple[FloatArray | None, FloatArray, float]:
    """Correct with an absolute attitude (the IMU driver's orientation).

    Args:
        P: 15x15 covariance; R: R_map_base.
        R_meas: measured R_map_base.
        covariance_body: its 3x3 covariance in the body tangent, rad^2.
        gate: chi-square gate (None: off).
    """
    # r = Log(R^T R_meas);  H = [0 0 I 0 0]
    H = np.zeros((3, 15))
    H[:, 6:9] = np.eye(3)
    noise = np.asarray(covariance_body, dtype=float) + np.eye(3) * 1e-10
    return ekf_update(P, log_so3(R.T @ R_meas), H, noise, gate)


def ekf_update_position(P: FloatArray, p: FloatArray, p_meas: FloatArray,
                        sigmas_m: FloatArray, gate: float | None = None
                        ) -> tuple[FloatArray | None, FloatArray, float]:
    """Correct with a map position (a GNSS fix in map), per-axis sigmas in m."""
    # r = p_meas - p;  H = [I 0 0 0 0]
    H = np.zeros((3, 15))
    H[:, 0:3] = np.eye(3)
    return ekf_update(P, p_meas - p, H, np.diag(np.asarray(sigmas_m, dtype=float) ** 2), gate)
