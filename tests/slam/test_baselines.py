"""The EKF and PnP baselines: propagation Jacobian, tracking, median filter and gate."""

from __future__ import annotations

import gtsam
import numpy as np

from slam import EstimatorConfig, RejectReason, make_estimator
from slam.ekf_math import ekf_predict, ekf_update_pose
from slam.runner import feed_run, score_against_truth


def _state_plus(x, dx):
    p, v, R, ba, bg = x
    return (p + dx[0:3], v + dx[3:6], R @ gtsam.Rot3.Expmap(dx[6:9]).matrix(),
            ba + dx[9:12], bg + dx[12:15])


def _state_minus(x, y):
    return np.concatenate([y[0] - x[0], y[1] - x[1],
                           gtsam.Rot3.Logmap(gtsam.Rot3(x[2].T @ y[2])),
                           y[3] - x[3], y[4] - x[4]])


def test_ekf_error_state_transition_matches_numerical_derivative() -> None:
    rng = np.random.default_rng(2)
    x0 = (rng.normal(size=3), rng.normal(size=3), gtsam.Rot3.Ypr(0.4, 0.1, -0.2).matrix(),
          rng.normal(0, 0.05, 3), rng.normal(0, 0.01, 3))
    accel, gyro, dt = np.array([0.3, -0.2, 9.9]), np.array([0.1, -0.3, 0.5]), 1e-3
    q = np.zeros(4)

    def step(x):
        p, v, R, _ = ekf_predict(x[0], x[1], x[2], np.zeros((15, 15)), accel, gyro, x[3], x[4],
                                 dt, q)
        return (p, v, R, x[3], x[4])

    # P -> F P F^T + Q is all ekf_predict exposes of F. With q = 0 and P = e_j e_j^T it
    # returns f_j f_j^T (f_j the j-th column of F), which gives f_j up to its sign; F is
    # I + A dt, so F_jj > 0 fixes the sign. F itself then meets the numerical Jacobian,
    # where F F^T alone would hide a sign error in any off-diagonal block.
    F = np.zeros((15, 15))
    for j in range(15):
        P = np.zeros((15, 15))
        P[j, j] = 1.0
        _, _, _, column_outer = ekf_predict(x0[0], x0[1], x0[2], P, accel, gyro, x0[3],
                                            x0[4], dt, q)
        F[:, j] = column_outer[:, j] / np.sqrt(column_outer[j, j])
    y0 = step(x0)
    numerical = np.zeros((15, 15))
    h = 1e-6
    for j in range(15):
        d = np.zeros(15)
        d[j] = h
        plus = _state_minus(y0, step(_state_plus(x0, d)))
        minus = _state_minus(y0, step(_state_plus(x0, -d)))
        numerical[:, j] = (plus - minus) / (2 * h)
    # The filter's F is first order in dt: it leaves out the dt^2 / 2 terms of the
    # position (|R [f]x| dt^2 / 2 ~ 5e-6 here) that the numerical Jacobian contains.
    np.testing.assert_allclose(F, numerical, atol=1e-5)
    # Every block the filter couples is exercised: attitude into velocity is about
    # |f| dt = 1e-2, far above the tolerance.
    assert np.abs(F[3:6, 6:9]).max() > 100 * 1e-5


def test_ekf_update_moves_toward_the_measurement_and_shrinks_covariance() -> None:
    P = np.eye(15) * 0.01
    dx, P_next, d2 = ekf_update_pose(P, np.zeros(3), np.eye(3), np.array([0.1, 0, 0]),
                                     np.eye(3), 0.1, 0.1, None)
    assert dx is not None and 0 < dx[0] < 0.1
    assert np.trace(P_next) < np.trace(P) and d2 > 0
    rejected, _, _ = ekf_update_pose(P, np.zeros(3), np.eye(3), np.array([5.0, 0, 0]),
                                     np.eye(3), 0.1, 0.1, 22.46)
    assert rejected is None


def test_ekf_median_filter_runs_and_still_tracks(layout, camera, rig, clean_run) -> None:
    config = EstimatorConfig(layout=layout, camera=camera, rig=rig, ekf_median_window=5)
    errors = score_against_truth(feed_run(make_estimator("ekf", config), clean_run),
                                 clean_run, skip_s=1.0)
    assert errors.rmse_m() < 0.04


def test_ekf_and_pnp_track_a_clean_run(layout, camera, rig, clean_run) -> None:
    config = EstimatorConfig(layout=layout, camera=camera, rig=rig)
    for name, limit in (("ekf", 0.03), ("pnp", 0.01)):
        errors = score_against_truth(feed_run(make_estimator(name, config), clean_run),
                                     clean_run, skip_s=1.0)
        assert errors.rmse_m() < limit, name


def test_ekf_gate_rejects_flipped_frames_only_when_enabled(layout, camera, rig,
                                                           alvar_run) -> None:
    gated = EstimatorConfig(layout=layout, camera=camera, rig=rig, ekf_gate=22.46)
    estimator = make_estimator("ekf", gated)
    feed_run(estimator, alvar_run)
    assert estimator.history.rejected_counts().get(RejectReason.MAHALANOBIS.value, 0) > 0
    plain = make_estimator("ekf", EstimatorConfig(layout=layout, camera=camera, rig=rig))
    feed_run(plain, alvar_run)
    assert plain.history.rejected_counts().get(RejectReason.MAHALANOBIS.value, 0) == 0
