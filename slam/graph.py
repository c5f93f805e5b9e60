"""The factor-graph estimator: IMU preintegration and ambiguity-aware robust tag factors
on an incremental fixed-lag smoother (iSAM2), so the cost per frame stays flat.

State per camera keyframe k: X_k = T_map_base, V_k (map velocity), B_k (IMU bias).
This module is the stateful shell: it builds each keyframe, asks the tag paths for
their factors and solves. `slam.frame_tags` routes each tag of a frame (and says why);
`slam.corner_tags` (corner projection factors on pinned landmarks and their gate),
`slam.pose_tags` (IPPE branch gating, pose-only tags, the per-frame PnP prior),
`slam.bundle_jump` (the ar_track_alvar bundle-jump hypothesis), `slam.start_hold` (a
bundled start held until the gyro confirms it), and `slam.factors` (the measurement
math and native factors they all use).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import replace
from functools import partial
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

import slam.relocalize as reloc
from slam.config import EstimatorConfig, Mode, TagFactorKind
from slam.corner_tags import CornerLandmarks
from slam.errors import EstimatorError
from slam.factors import (
    POSE_ONLY_INIT_FACTOR,
    corner_camera,
    imu_params,
    pnp_base_pose,
    tilt_from_specific_force,
)
from slam.frame_tags import FrameContext, add_frame_tags
from slam.health import EstimatorHistory, RejectReason, UpdateReport, reasons_tuple
from slam.keyframes import (
    add_surface_factors,
    batch_solution,
    fused_truth_intervals,
    initial_priors,
    new_smoother,
    truth_prior,
)
from slam.odometry import (
    OdometryDelta,
    advance_odometry,
    aiding_factors,
    blind_start_pose,
    imu_attitude_map,
    low_pass,
    start_odometry,
)
from slam.pose_tags import seen_by_tags
from slam.start_hold import HeldEvent, StartHold, held_report
from slam.trajectory import Trajectory
from slam.window import OnlineTrack, rebuild_smoother
from tags.types import (
    FloatArray,
    GpsFix,
    ImuSample,
    OdometryMeasurement,
    Pose3,
    StateEstimate,
    TagObservation,
    TruthPose,
)

__all__ = ["FactorGraphEstimator"]

# Time constant of the filtered body rate (StateEstimate), s.
_RATE_TAU_S = 0.1
# Growth of the pose covariance per second between solutions, for gating (rot, trans).
_PREDICTION_GROWTH = np.array([0.05**2] * 3 + [0.05**2] * 3)


class FactorGraphEstimator:
    """berth's `fg` estimator (see the module docstring); implements slam.Estimator."""

    def __init__(self, config: EstimatorConfig) -> None:
        self._config = config
        self._poses = config.tag_factor in (TagFactorKind.POSE, TagFactorKind.BOTH)
        self._T_base_cam = config.rig.T_base_cam
        # The corner path (None when tags enter as poses only).
        self._corner_landmarks = CornerLandmarks(config, corner_camera(config.camera),
                                                 self._T_base_cam) \
            if config.tag_factor in (TagFactorKind.CORNERS, TagFactorKind.BOTH) else None
        self._frame = FrameContext(config, self._corner_landmarks, self._T_base_cam,
                                   self._poses)
        self._R_base_imu = np.asarray(config.rig.T_base_imu.rotation().matrix())
        self._smoother = new_smoother(self._config)
        self._relocalizer = None if config.relocalize_after_s is None else \
            reloc.RelocalizationMonitor(reloc.RelocalizationSettings(
                after_s=config.relocalize_after_s,
                pose_only_after_s=max(config.relocalize_after_s,
                                      (config.bundle_jump_max_s or 0.0) + 1.0)))
        self._reinitialised_ns: list[int] = []
        self._hold = StartHold.for_config(config)
        self._rate_filtered: FloatArray | None = None
        self._rate_stamp_ns: int | None = None
        self._imu_params = imu_params(config) if config.use_imu else None
        # IMU preintegration since the last keyframe (PreintegratedCombinedMeasurements).
        self._preintegrated: Any = None
        self._imu_stamp_ns: int | None = None
        self._last_imu: ImuSample | None = None
        self._accel_recent: deque[FloatArray] = deque(maxlen=100)
        self._k = -1
        self._t0_ns: int | None = None
        self._prev_t_s = 0.0
        self._prev2_t_s = 0.0
        # The last keyframe's solved gtsam.NavState (pose + velocity), predicted from.
        self._nav_at_keyframe: Any = None
        self._bias: Any = gtsam.imuBias.ConstantBias()
        self._pose: Pose3 | None = None
        self._prev_pose: Pose3 | None = None
        self._prev_stamp_ns = 0
        # Marginal covariance of the last keyframe's T_map_base (rot, trans), for gating.
        self._pose_cov = np.eye(6) * 0.01
        self._last_accept_ns: int | None = None
        self._truth: deque[TruthPose] = deque()
        self._gps: deque[GpsFix] = deque(maxlen=50)
        self._odom: OdometryDelta | None = None
        self._attitude: tuple[FloatArray, FloatArray] | None = None
        self._fused_truth_ns: list[int] = []
        self._history = EstimatorHistory(config.history_frames)
        self._online = OnlineTrack(config.history_frames)
        self._window: deque[tuple[int, int, float]] = deque()
        self._smoothed: dict[int, tuple[int, Pose3]] = {}
        self._batch_graph: Any = gtsam.NonlinearFactorGraph() if config.smoother_batch else None
        self._batch_values: Any = gtsam.Values() if config.smoother_batch else None

    # ---- inputs -------------------------------------------------------------------------

    def add_imu(self, sample: ImuSample) -> None:
        """Add one IMU sample; integrate it into the current preintegration window."""
        if self._config.fuse_imu_orientation:
            self._attitude = imu_attitude_map(sample, self._R_base_imu)
        if self._hold is not None:
            self._hold.add_imu(sample)
        if self._imu_params is None:
            return
        if self._preintegrated is None:
            self._accel_recent.append(np.asarray(sample.accel_mps2, dtype=float))
        elif self._imu_stamp_ns is not None and sample.stamp_ns > self._imu_stamp_ns:
            dt_s = (sample.stamp_ns - self._imu_stamp_ns) * 1e-9
            self._preintegrated.integrateMeasurement(
                np.asarray(sample.accel_mps2, dtype=float),
                np.asarray(sample.gyro_radps, dtype=float), dt_s)
            self._imu_stamp_ns = sample.stamp_ns
        self._last_imu = sample
        self._filter_body_rate(sample)

    def _filter_body_rate(self, sample: ImuSample) -> None:
        # w_f += dt / (tau + dt) (w - w_f): a first-order low-pass of the body rate.
        dt_s = 0.0 if self._rate_stamp_ns is None else (sample.stamp_ns - self._rate_stamp_ns)
        self._rate_filtered = low_pass(self._rate_filtered, self._body_rate(),
                                       max(0.0, dt_s * 1e-9), _RATE_TAU_S)
        self._rate_stamp_ns = sample.stamp_ns

    def add_odometry(self, measurement: OdometryMeasurement) -> None:
        """Integrate one odometry message into the motion since the last keyframe."""
        self._odom = advance_odometry(self._odom or start_odometry(measurement.stamp_ns),
                                      measurement.stamp_ns, measurement)

    def add_gps(self, fix: GpsFix) -> None:
        """Queue a GNSS fix for the next keyframe (ignored without `gps_origin`)."""
        if self._config.gps_origin is not None:
            self._gps.append(fix)

    def add_truth(self, truth: TruthPose) -> None:
        """Queue a drone truth pose (fused only with `fuse_truth`)."""
        if self._config.fuse_truth:
            self._truth.append(truth)

    @property
    def history(self) -> EstimatorHistory:
        """Per-frame update records."""
        return self._history

    @property
    def reinitialisation_stamps_ns(self) -> list[int]:
        """Frame stamps at which the estimator re-initialised from a global PnP."""
        return list(self._reinitialised_ns)

    @property
    def truth_segments_start_ns(self) -> int | None:
        """Stamp the truth-fusion segments are counted from (the first keyframe), ns."""
        return self._t0_ns

    @property
    def fused_truth_stamps_ns(self) -> list[int]:
        """Keyframe stamps at which a truth prior was fused (score the others)."""
        return list(self._fused_truth_ns)

    @property
    def fused_truth_intervals_ns(self) -> list[tuple[int, int]]:
        """Closed [first, last] stamp intervals of fused truth (`metrics.held_out_mask`)."""
        return fused_truth_intervals(self._fused_truth_ns, self._t0_ns,
                                     self._config.truth_fusion_segments_s)

    # ---- camera frames ------------------------------------------------------------------

    def add_tags(self, stamp_ns: int, observations: Sequence[TagObservation]) -> UpdateReport:
        """Add one camera frame: a keyframe with its IMU, tag and boat factors; solve.

        Raises:
            EstimatorError: if the smoother fails (indeterminate system).
        """
        start = time.perf_counter()
        cpu_start = time.process_time()
        obs = list(observations)
        if self._hold is not None and self._k < 0 and self._hold.wants(obs):
            dropped, held = self._hold.add_frame(stamp_ns, obs)
            for dropped_report in dropped:
                self._history.append(dropped_report)
            return held_report(stamp_ns, obs) if held is None else self._replay_held(held)
        if self._k < 0:
            report = self._try_initialise(stamp_ns, obs, start)
        elif stamp_ns <= self._prev_stamp_ns:
            report = UpdateReport(stamp_ns, 0.0, 0, ((RejectReason.NOT_INITIALISED, len(obs)),))
        else:
            report = self._update(stamp_ns, obs, start)
        report = replace(report, update_cpu_ms=(time.process_time() - cpu_start) * 1e3)
        self._history.append(report)
        return report

    def _replay_held(self, events: list[HeldEvent]) -> UpdateReport:
        # The start settled (slam.start_hold): initialise at its first frame, replay the rest.
        self._hold, reports = None, []
        for stamp_ns, sample, obs in events:
            if sample is not None:
                self.add_imu(sample)
            elif obs is not None:
                reports.append(self.add_tags(stamp_ns, obs))
        return reports[-1]

    def _try_initialise(self, stamp_ns: int, obs: list[TagObservation],
                        start: float) -> UpdateReport:
        config = self._config
        solved = pnp_base_pose(obs, config)
        # Pose-only tags' synthesized corners disagree by the detector's pose noise (a
        # few px on ar_track_alvar), so their PnP is judged more leniently.
        pose_only = bool(obs) and not any(o.corners_measured for o in obs)
        limit_px = config.init_max_rms_px * (POSE_ONLY_INIT_FACTOR if pose_only else 1.0)
        blind = solved is None or solved[1] > limit_px
        if blind and not (config.initialise_without_tags and self._aided()):
            ms = (time.perf_counter() - start) * 1e3
            return UpdateReport(stamp_ns, ms, 0, ((RejectReason.NOT_INITIALISED, len(obs)),)
                                if obs else (), lost=True)
        T_map_base = self._blind_start(stamp_ns) if blind or solved is None else solved[0]
        if not blind and self._imu_params is not None and self._accel_recent:
            accel_base = self._R_base_imu @ np.mean(np.array(self._accel_recent), axis=0)
            roll, pitch = tilt_from_specific_force(accel_base)
            T_map_base = gtsam.Pose3(gtsam.Rot3.Ypr(T_map_base.rotation().yaw(), pitch, roll),
                                     T_map_base.translation())
        self._k = 0
        self._t0_ns = stamp_ns
        graph, values, stamps = initial_priors(0, 0.0, T_map_base, gtsam.imuBias.ConstantBias(),
                                                self._imu_params is not None, config)
        return self._solve_and_report(stamp_ns, 0.0, obs, graph, values, stamps,
                                      T_map_base, start, initial=True)

    def _reinitialise(self, stamp_ns: int, t_s: float, obs: list[TagObservation],
                      T_map_base: Pose3, start: float) -> UpdateReport:
        # Restart the smoother at this keyframe from the frame's own PnP pose, keeping
        # the IMU bias (the sensor did not change) and, with an IMU, the tilt it tracked.
        assert self._pose is not None
        if self._imu_params is not None:
            roll_pitch = self._pose.rotation()
            T_map_base = gtsam.Pose3(gtsam.Rot3.Ypr(T_map_base.rotation().yaw(),
                                                    roll_pitch.pitch(), roll_pitch.roll()),
                                     T_map_base.translation())
        if self._config.mode is Mode.SMOOTHER:
            self._write_out_leaving(math.inf)
        self._smoother = new_smoother(self._config)
        self._frame.reset()
        # Odometry since the abandoned keyframe would tie the restart to a key that is
        # no longer in the smoother: it restarts with the next message.
        self._odom = None
        # No constant-velocity step from the abandoned estimate (camera-only motion).
        self._prev_pose = self._pose = None
        graph, values, stamps = initial_priors(self._k, t_s, T_map_base, self._bias,
                                                self._imu_params is not None, self._config)
        report = self._solve_and_report(stamp_ns, t_s, obs, graph, values, stamps,
                                        T_map_base, start, initial=True)
        self._reinitialised_ns.append(stamp_ns)
        return replace(report, reinitialised=True)

    def _update(self, stamp_ns: int, obs: list[TagObservation], start: float) -> UpdateReport:
        assert self._pose is not None and self._t0_ns is not None
        config = self._config
        k = self._k + 1
        t_s = (stamp_ns - self._t0_ns) * 1e-9
        dt_s = t_s - self._prev_t_s
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        if self._imu_params is not None:
            self._integrate_to(stamp_ns)
            nav_pred = self._preintegrated.predict(self._nav_at_keyframe, self._bias)
            T_pred = nav_pred.pose()
            graph.add(gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k),
                                              self._preintegrated))
            values.insert(V(k), nav_pred.velocity())
            values.insert(B(k), self._bias)
            stamps[V(k)] = stamps[B(k)] = t_s
        else:
            # Constant-velocity guess; the factor itself is a random walk on the pose.
            assert self._prev_pose is not None
            step = self._prev_pose.between(self._pose)
            scale = dt_s / max(self._prev_t_s - self._prev2_t_s, 1e-3)
            T_pred = self._pose.compose(gtsam.Pose3.Expmap(gtsam.Pose3.Logmap(step) *
                                                           min(scale, 3.0)))
            if self._odom is not None and self._odom.messages:
                T_bc = config.rig.T_base_odom
                T_pred = self._pose.compose(T_bc.compose(advance_odometry(
                    self._odom, stamp_ns).T_start_now).compose(T_bc.inverse()))
            sigmas = np.array([config.random_walk_sigma_radps] * 3 +
                              [config.random_walk_sigma_mps] * 3) * max(dt_s, 1e-3)
            graph.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), gtsam.Pose3(),
                                               gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
        values.insert(X(k), T_pred)
        stamps[X(k)] = t_s
        self._k = k
        return self._solve_and_report(stamp_ns, t_s, obs, graph, values, stamps, T_pred, start,
                                      initial=False, dt_s=dt_s)

    def _integrate_to(self, stamp_ns: int) -> None:
        # Hold the last IMU sample up to the frame time so the keyframe sits exactly there.
        if self._last_imu is not None and self._imu_stamp_ns is not None \
                and stamp_ns > self._imu_stamp_ns:
            dt_s = (stamp_ns - self._imu_stamp_ns) * 1e-9
            self._preintegrated.integrateMeasurement(
                np.asarray(self._last_imu.accel_mps2, dtype=float),
                np.asarray(self._last_imu.gyro_radps, dtype=float), dt_s)
            self._imu_stamp_ns = stamp_ns

    def _lost_at(self, stamp_ns: int) -> bool:
        return self._last_accept_ns is None or \
            (stamp_ns - self._last_accept_ns) * 1e-9 > self._config.lost_after_s

    def _aided(self) -> bool:
        return self._last_imu is not None or self._odom is not None or bool(self._gps)

    def _blind_start(self, stamp_ns: int) -> Pose3:
        accel = self._R_base_imu @ np.mean(np.array(self._accel_recent), axis=0) \
            if self._accel_recent else None
        return blind_start_pose(stamp_ns, self._gps, accel, self._attitude, self._config)

    def _add_aiding_factors(self, k: int, stamp_ns: int, T_pred: Pose3, graph: Any) -> None:
        # Odometry, IMU attitude and GNSS (slam.odometry builds the factors); a keyframe
        # that odometry or GNSS aids is not dead reckoning, so it counts for `lost`.
        velocity = None if self._imu_params is None else (V(k), np.asarray(
            T_pred.rotation().matrix()))
        factors, self._odom, aided = aiding_factors(
            X(k - 1) if k > 0 else None, X(k), stamp_ns, self._odom, self._attitude,
            self._gps, self._config, velocity)
        self._attitude = None
        for factor in factors:
            graph.add(factor)
        if aided:
            self._last_accept_ns = stamp_ns

    def _add_boat_factors(self, k: int, stamp_ns: int, t_s: float, T_pred: Pose3, graph: Any,
                          stamps: dict[int, float]) -> None:
        config = self._config
        self._add_aiding_factors(k, stamp_ns, T_pred, graph)
        add_surface_factors(k, t_s, T_pred, config, graph, stamps)
        if (self._imu_params is not None and config.lost_speed_sigma_mps is not None
                and k > 0 and self._lost_at(stamp_ns)):
            # Blind for a while: keep the IMU from running away; released on re-acquisition.
            graph.add(gtsam.PriorFactorVector(V(k), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(
                3, config.lost_speed_sigma_mps)))
        if config.fuse_truth and self._t0_ns is not None:
            truth = truth_prior(k, stamp_ns, self._t0_ns, self._truth, config)
            if truth is not None:
                graph.add(truth)
                self._fused_truth_ns.append(stamp_ns)

    def _solve_and_report(self, stamp_ns: int, t_s: float, obs: list[TagObservation],
                          graph: Any, values: Any, stamps: dict[int, float], T_pred: Pose3,
                          start: float, initial: bool, dt_s: float = 0.0) -> UpdateReport:
        config = self._config
        k = self._k
        # Always gate against the prediction: the marginal covariance grows by itself
        # while no tag is accepted, so a lost filter widens its gate instead of
        # dropping it (a 2 s flip episode must not be let in after lost_after_s).
        P_pred = None if initial else self._pose_cov + _PREDICTION_GROWTH * dt_s
        tally = add_frame_tags(self._frame, k, t_s, self._prev_t_s, obs, T_pred, P_pred,
                               graph, values, stamps)
        if P_pred is not None:
            T_reinit = None if self._relocalizer is None else self._relocalizer.observe(
                stamp_ns, reloc.disagreeing_pnp_pose(obs, T_pred, P_pred, tally, config),
                not any(o.corners_measured for o in obs),
                partial(reloc.frame_position_hint, obs, self._T_base_cam, config),
                clean=tally.accepted > 0 and not reloc.gated(tally),
                witnessed=partial(self._frame.mirror_witness, obs, T_pred, P_pred))
            if T_reinit is None:
                T_reinit = self._frame.believed_jump_restart(obs)
            if T_reinit is not None:
                return self._reinitialise(stamp_ns, t_s, obs, T_reinit, start)
        self._add_boat_factors(k, stamp_ns, t_s, T_pred, graph, stamps)
        if self._batch_graph is not None and self._batch_values is not None:
            self._batch_graph.push_back(graph)
            self._batch_values.insert(values)
        try:
            if config.mode is Mode.SMOOTHER and not initial:
                self._write_out_leaving(t_s)
            self._smoother.update(graph, values, stamps)
            extra = config.extra_iterations if self._imu_params is not None \
                else max(1, config.extra_iterations)
            for _ in range(extra):
                self._smoother.update()
            pose = self._smoother.calculateEstimatePose3(X(k))
            if initial or k % config.covariance_every_frames == 0:
                self._pose_cov = np.asarray(self._smoother.marginalCovariance(X(k)), dtype=float)
            P = self._pose_cov
            if self._imu_params is not None:
                velocity = np.asarray(self._smoother.calculateEstimateVector(V(k)), dtype=float)
                self._bias = self._smoother.calculateEstimateConstantBias(B(k))
            else:
                velocity = np.zeros(3)
            if k > 0 and k % (config.rebuild_every_frames or k + 1) == 0:
                self._smoother = rebuild_smoother(self._smoother, new_smoother(config))
        except RuntimeError as exc:
            raise EstimatorError(f"smoother failed at frame {k} ({stamp_ns} ns): {exc}") from exc
        self._frame.observe_fit(pose)
        if seen_by_tags(tally, config.seen_max_sigma_m):
            self._last_accept_ns = stamp_ns
        self._prev2_t_s = self._prev_t_s
        self._prev_t_s = t_s
        self._prev_stamp_ns = stamp_ns
        self._prev_pose, self._pose = self._pose, pose
        if self._prev_pose is None:
            self._prev_pose = pose
        if self._imu_params is not None:
            self._nav_at_keyframe = gtsam.NavState(pose, velocity)
            self._preintegrated = gtsam.PreintegratedCombinedMeasurements(self._imu_params,
                                                                          self._bias)
            self._imu_stamp_ns = stamp_ns
        self._online.append(stamp_ns, pose)
        if config.mode is Mode.SMOOTHER:
            self._window.append((k, stamp_ns, t_s))
        lost = self._lost_at(stamp_ns)
        estimate = StateEstimate(stamp_ns, pose, velocity, self._body_rate(), P, lost,
                                 self._rate_filtered)
        ms = (time.perf_counter() - start) * 1e3
        return UpdateReport(
            stamp_ns, ms, tally.accepted, reasons_tuple(tally.rejected), tally.flips,
            float(np.mean(tally.innovations)) if tally.innovations else float("nan"),
            float(np.max(tally.innovations)) if tally.innovations else float("nan"),
            lost, np.diag(P).copy(), estimate, rejected_tag_ids=tuple(tally.rejected_ids))

    def _write_out_leaving(self, t_s: float) -> None:
        # Before an update at t_s, the smoother will marginalize every key older than
        # t_s - lag: write those out now, smoothed by everything seen so far.
        while self._window and self._window[0][2] < t_s - self._config.lag_s + 1e-6:
            key_index, key_ns, _ = self._window.popleft()
            self._smoothed[key_index] = (key_ns, self._smoother.calculateEstimatePose3(
                X(key_index)))

    def _body_rate(self) -> FloatArray:
        if self._last_imu is None:
            return np.zeros(3)
        gyro = np.asarray(self._last_imu.gyro_radps, dtype=float)
        return np.asarray(self._R_base_imu @ (gyro - np.asarray(self._bias.gyroscope())))

    # ---- outputs ------------------------------------------------------------------------

    def latest(self) -> StateEstimate | None:
        """Return the estimate predicted to the latest IMU sample (or the last frame)."""
        if self._pose is None:
            return None
        lost = self._lost_at(self._imu_stamp_ns or self._prev_stamp_ns)
        if self._preintegrated is None or self._nav_at_keyframe is None \
                or self._imu_stamp_ns is None:
            return StateEstimate(self._prev_stamp_ns, self._pose, np.zeros(3),
                                 np.zeros(3), self._pose_cov, lost)
        nav = self._preintegrated.predict(self._nav_at_keyframe, self._bias)
        return StateEstimate(self._imu_stamp_ns, nav.pose(), np.asarray(nav.velocity()),
                             self._body_rate(), self._pose_cov, lost, self._rate_filtered)

    def finish(self) -> Trajectory:
        """Return the causal per-frame trajectory (ONLINE) or the smoothed one (SMOOTHER)."""
        if self._hold is not None and self._hold.holding:
            self._replay_held(self._hold.release())
        if self._config.mode is Mode.ONLINE or self._k < 0:
            return self._online.trajectory()
        if self._batch_graph is not None and self._batch_values is not None:
            return batch_solution(self._batch_graph, self._batch_values,
                                  list(self._online.stamps_ns), list(self._online.poses))
        for key_index, key_ns, _ in self._window:
            self._smoothed[key_index] = (key_ns, self._smoother.calculateEstimatePose3(
                X(key_index)))
        self._window.clear()
        items = [self._smoothed[i] for i in sorted(self._smoothed)]
        return Trajectory.from_poses([s for s, _ in items], [p for _, p in items])
