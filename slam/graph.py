"""The factor-graph estimator: IMU preintegration and ambiguity-aware robust tag factors
on an incremental fixed-lag smoother (iSAM2), so the cost per frame stays flat.

State per camera keyframe k: X_k = T_map_base, V_k (map velocity), B_k (IMU bias).
Tag corners are landmarks L shared per tag corner, pinned by tight priors at their
surveyed positions; the camera offset enters each projection factor as body_P_sensor.
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, L, V, X

from slam.config import EstimatorConfig, Mode, TagFactorKind
from slam.errors import EstimatorError
from slam.factors import (
    base_pose_from_tag,
    choose_branch,
    corner_camera,
    corner_gate_px,
    corner_noise,
    corner_projection_factor,
    frame_pose_from_branches,
    imu_params,
    pnp_base_pose,
    pose_innovation,
    pose_measurement_sigmas,
    robust_noise,
    tilt_from_specific_force,
    truth_fused_at,
    water_surface_prior,
    with_mirror_branch,
)
from slam.health import EstimatorHistory, RejectReason, UpdateReport, reasons_tuple
from slam.odometry import (
    OdometryDelta,
    advance_odometry,
    aiding_factors,
    blind_start_pose,
    imu_attitude_map,
    start_odometry,
)
from slam.trajectory import Trajectory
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

# Tight enough that the surveyed corners do not move, loose enough for iSAM2's conditioning.
_LANDMARK_SIGMA_M = 1.0e-4
# Growth of the pose covariance per second between solutions, for gating (rot, trans).
_PREDICTION_GROWTH = np.array([0.05**2] * 3 + [0.05**2] * 3)
# Noise of the frame pose from a multi-tag PnP on pose-only tags (rad, m).
_FRAME_PNP_SIGMA_RAD = 0.01
_FRAME_PNP_SIGMA_M = 0.01
# PnP RMS error up to which those sigmas hold; beyond, they grow in proportion, px.
_FRAME_PNP_REFERENCE_PX = 1.0
# Multiplier of init_max_rms_px when a frame holds only pose-only (alvar) tags.
_POSE_ONLY_INIT_FACTOR = 4.0
# How far a bundle jump's offset may move between frames (rot rad^2, trans m^2): the
# mirrored camera slides with the boat (tools.sim: 10 cm and 3 deg per 0.2 s at most).
_JUMP_DRIFT = np.array([0.05**2] * 3 + [0.1**2] * 3)
# chi2(6) 99.9 %: the onset's rejected tags must all agree on one offset.
_JUMP_AGREE_GATE = 22.46
# Landmark keys per frame when they are not shared (tag ids below 4096).
_MAX_TAG_CORNERS = 4 * 4096


@dataclass(frozen=True)
class _PoseTag:
    """A pose-path tag branch: accepted (with its factor) or a bundle jump's evidence."""

    observation: TagObservation
    T_cam_tag: Pose3  # the chosen branch
    factor: Any  # its robust PriorFactorPose3 (None for a rejected tag)
    innovation: FloatArray  # pose_innovation(T_pred, its T_map_base)
    sigmas: FloatArray  # its 6 measurement sigmas


def _fuse(tags: list[_PoseTag]) -> tuple[FloatArray, FloatArray] | None:
    """Return the information-weighted mean of tags' innovations and its covariance."""
    if not tags:
        return None
    info = [np.diag(1.0 / t.sigmas**2) for t in tags]
    cov: FloatArray = np.asarray(np.linalg.inv(sum(info)), dtype=float)
    # e = (sum R_i^-1)^-1 sum R_i^-1 e_i
    return cov @ sum(w @ t.innovation for w, t in zip(info, tags, strict=True)), cov


def _fits(tag: _PoseTag, mean: FloatArray, cov: FloatArray) -> bool:
    """Return True if a tag's innovation is within the chi2(6) gate of (mean, cov)."""
    r = tag.innovation - mean
    return float(r @ np.linalg.solve(cov + np.diag(tag.sigmas**2), r)) <= _JUMP_AGREE_GATE


def _agree(tags: list[_PoseTag], mean: FloatArray) -> bool:
    """Return True if every tag's innovation is within the chi2(6) gate of `mean`."""
    return all(float(((t.innovation - mean) / t.sigmas) @ ((t.innovation - mean) / t.sigmas))
               <= _JUMP_AGREE_GATE for t in tags)


class FactorGraphEstimator:
    """berth's `fg` estimator (see the module docstring); implements slam.Estimator."""

    def __init__(self, config: EstimatorConfig) -> None:
        self._config = config
        self._corners = config.tag_factor in (TagFactorKind.CORNERS, TagFactorKind.BOTH)
        self._poses = config.tag_factor in (TagFactorKind.POSE, TagFactorKind.BOTH)
        self._corner_camera = corner_camera(config.camera) if self._corners else None
        self._T_base_cam = config.rig.T_base_cam
        self._focal_px = float(config.camera.K[0, 0])
        self._corner_noise = corner_noise(config.corner_sigma_px, config.robust_kernel,
                                          config.robust_k)
        self._landmark_noise = gtsam.noiseModel.Isotropic.Sigma(3, _LANDMARK_SIGMA_M)
        self._corners_map = {spec.tag_id: spec.corners_map() for spec in config.layout}
        self._R_base_imu = np.asarray(config.rig.T_base_imu.rotation().matrix())
        isam_params = gtsam.ISAM2Params()
        # Camera-only guesses are poorer; relinearizing finer is what made tagslam_test
        # agree with TagSLAM to 2 mm (with the IMU it costs 1.8x CPU for nothing).
        isam_params.setRelinearizeThreshold(
            config.relinearize_threshold if config.use_imu
            else min(config.relinearize_threshold, 0.001))
        isam_params.relinearizeSkip = 1
        self._smoother = gtsam.IncrementalFixedLagSmoother(config.lag_s, isam_params)
        self._imu_params = imu_params(config) if config.use_imu else None
        self._pim: Any = None
        self._imu_stamp_ns: int | None = None
        self._last_imu: ImuSample | None = None
        self._accel_recent: deque[FloatArray] = deque(maxlen=100)
        self._k = -1
        self._t0_ns: int | None = None
        self._prev_t_s = 0.0
        self._prev2_t_s = 0.0
        self._nav: Any = None
        self._bias: Any = gtsam.imuBias.ConstantBias()
        self._pose: Pose3 | None = None
        self._prev_pose: Pose3 | None = None
        self._prev_stamp_ns = 0
        self._P = np.eye(6) * 0.01
        self._landmark_t_s: dict[int, float] = {}
        self._last_accept_ns: int | None = None
        # A tracked bundle jump: (offset from the prediction, its covariance, onset s).
        self._jump: tuple[FloatArray, FloatArray, float] | None = None
        self._truth: deque[TruthPose] = deque()
        self._gps: deque[GpsFix] = deque(maxlen=50)
        self._odom: OdometryDelta | None = None
        self._attitude: tuple[FloatArray, FloatArray] | None = None
        self._fused_truth_ns: list[int] = []
        self._last_segment = -1
        self._history = EstimatorHistory()
        self._online_ns: list[int] = []
        self._online_poses: list[Pose3] = []
        self._window: deque[tuple[int, int, float]] = deque()
        self._smoothed: dict[int, tuple[int, Pose3]] = {}
        self._batch_graph: Any = gtsam.NonlinearFactorGraph() if config.smoother_batch else None
        self._batch_values: Any = gtsam.Values() if config.smoother_batch else None

    # ---- inputs -------------------------------------------------------------------------

    def add_imu(self, sample: ImuSample) -> None:
        """Add one IMU sample; integrate it into the current preintegration window."""
        if self._config.fuse_imu_orientation:
            self._attitude = imu_attitude_map(sample, self._R_base_imu)
        if self._imu_params is None:
            return
        if self._pim is None:
            self._accel_recent.append(np.asarray(sample.accel_mps2, dtype=float))
        elif self._imu_stamp_ns is not None and sample.stamp_ns > self._imu_stamp_ns:
            dt_s = (sample.stamp_ns - self._imu_stamp_ns) * 1e-9
            self._pim.integrateMeasurement(np.asarray(sample.accel_mps2, dtype=float),
                                           np.asarray(sample.gyro_radps, dtype=float), dt_s)
            self._imu_stamp_ns = sample.stamp_ns
        self._last_imu = sample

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
    def fused_truth_stamps_ns(self) -> list[int]:
        """Keyframe stamps at which a truth prior was fused (score the others)."""
        return list(self._fused_truth_ns)

    @property
    def fused_truth_intervals_ns(self) -> list[tuple[int, int]]:
        """Closed [first, last] stamp intervals of fused truth, one per fused segment.

        Pass them to `slam.metrics.held_out_mask` to score only the held-out poses.
        """
        intervals: list[tuple[int, int]] = []
        segment_s = self._config.truth_fusion_segments_s
        for stamp in self._fused_truth_ns:
            segment = -1 if segment_s is None or self._t0_ns is None else \
                int((stamp - self._t0_ns) * 1e-9 // segment_s)
            if intervals and (segment_s is None or self._last_segment == segment):
                intervals[-1] = (intervals[-1][0], stamp)
            else:
                intervals.append((stamp, stamp))
            self._last_segment = segment
        return intervals

    # ---- camera frames ------------------------------------------------------------------

    def add_tags(self, stamp_ns: int, observations: Sequence[TagObservation]) -> UpdateReport:
        """Add one camera frame: a keyframe with its IMU, tag and boat factors; solve.

        Raises:
            EstimatorError: if the smoother fails (indeterminate system).
        """
        start = time.perf_counter()
        cpu_start = time.process_time()
        obs = list(observations)
        if self._k < 0:
            report = self._try_initialise(stamp_ns, obs, start)
        elif stamp_ns <= self._prev_stamp_ns:
            report = UpdateReport(stamp_ns, 0.0, 0, ((RejectReason.NOT_INITIALISED, len(obs)),))
        else:
            report = self._update(stamp_ns, obs, start)
        report = replace(report, update_cpu_ms=(time.process_time() - cpu_start) * 1e3)
        self._history.append(report)
        return report

    def _try_initialise(self, stamp_ns: int, obs: list[TagObservation],
                        start: float) -> UpdateReport:
        config = self._config
        solved = pnp_base_pose(obs, config)
        # Pose-only tags' synthesized corners disagree by the detector's pose noise (a
        # few px on ar_track_alvar), so their PnP is judged more leniently.
        pose_only = bool(obs) and not any(o.corners_measured for o in obs)
        limit_px = config.init_max_rms_px * (_POSE_ONLY_INIT_FACTOR if pose_only else 1.0)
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
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        prior = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.1] * 3 + [0.1] * 3))
        graph.add(gtsam.PriorFactorPose3(X(0), T_map_base, prior))
        values.insert(X(0), T_map_base)
        stamps[X(0)] = 0.0
        if self._imu_params is not None:
            graph.add(gtsam.PriorFactorVector(V(0), np.zeros(3),
                                              gtsam.noiseModel.Isotropic.Sigma(3, 0.5)))
            graph.add(gtsam.PriorFactorConstantBias(
                B(0), gtsam.imuBias.ConstantBias(),
                gtsam.noiseModel.Diagonal.Sigmas(np.array([0.1] * 3 + [0.01] * 3))))
            values.insert(V(0), np.zeros(3))
            values.insert(B(0), gtsam.imuBias.ConstantBias())
            stamps[V(0)] = stamps[B(0)] = 0.0
        return self._solve_and_report(stamp_ns, 0.0, obs, graph, values, stamps,
                                      T_map_base, start, initial=True)

    def _update(self, stamp_ns: int, obs: list[TagObservation], start: float) -> UpdateReport:
        assert self._pose is not None and self._t0_ns is not None
        config = self._config
        k = self._k + 1
        t_s = (stamp_ns - self._t0_ns) * 1e-9
        dt_s = t_s - self._prev_t_s
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        if self._imu_params is not None:
            self._integrate_to(stamp_ns)
            nav_pred = self._pim.predict(self._nav, self._bias)
            T_pred = nav_pred.pose()
            graph.add(gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k),
                                              self._pim))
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
            self._pim.integrateMeasurement(np.asarray(self._last_imu.accel_mps2, dtype=float),
                                           np.asarray(self._last_imu.gyro_radps, dtype=float),
                                           dt_s)
            self._imu_stamp_ns = stamp_ns

    def _lost_at(self, stamp_ns: int) -> bool:
        if self._last_accept_ns is None:
            return True
        return (stamp_ns - self._last_accept_ns) * 1e-9 > self._config.lost_after_s

    def _add_tag_factors(self, k: int, t_s: float, obs: list[TagObservation], T_pred: Pose3,
                         P_pred: FloatArray | None, graph: Any, values: Any,
                         stamps: dict[int, float]) -> tuple[int, Counter[RejectReason], int,
                                                            list[float]]:
        config = self._config
        rejected: Counter[RejectReason] = Counter()
        accepted = flips = 0
        innovations: list[float] = []
        pose_only: list[_PoseTag] = []
        # Reported poses of rejected tags, and branches held back as a tracked bundle
        # jump's: the evidence for starting and following one (_track_bundle_jump).
        outliers: list[_PoseTag] = []
        jumped: list[_PoseTag] = []
        jump = self._current_jump(t_s)
        T_map_cam_pred = T_pred.compose(self._T_base_cam)
        predicted_px = self._predict_corners_px(obs, T_map_cam_pred) if self._corners else {}
        for o in obs:
            spec = config.layout.get(o.tag_id)
            if spec is None:
                rejected[RejectReason.UNKNOWN_TAG] += 1
                continue
            if o.viewing_angle_rad > config.max_viewing_angle_rad:
                rejected[RejectReason.VIEW_ANGLE] += 1
                continue
            if self._corners and o.corners_measured:
                corners_map = self._corners_map[o.tag_id]
                residual = predicted_px[o.tag_id] - o.corners_px
                rms = float(np.sqrt(np.mean(np.sum(residual**2, axis=1)))) \
                    if np.all(np.isfinite(residual)) else math.inf
                if P_pred is not None and rms > corner_gate_px(
                        config.corner_gate_px, P_pred, o.range_m, self._focal_px):
                    rejected[RejectReason.REPROJECTION] += 1
                    innovations.append(rms / config.corner_sigma_px)
                    continue
                innovations.append(rms / config.corner_sigma_px)
                assert self._corner_camera is not None
                measured_px = self._corner_camera.measurement_px(o.corners_px)
                for c in range(4):
                    key = self._landmark_key(k, o.tag_id, c)
                    if not self._landmark_alive(key):
                        values.insert(key, corners_map[c])
                        graph.add(gtsam.PriorFactorPoint3(
                            key, corners_map[c],
                            self._landmark_noise))
                    self._landmark_t_s[key] = t_s
                    stamps[key] = t_s
                    graph.add(corner_projection_factor(
                        measured_px[c], self._corner_noise, X(k), key,
                        self._corner_camera.calibration, self._T_base_cam))
                accepted += 1
                if not self._poses:
                    continue
            if self._poses or not o.corners_measured:
                if not o.corners_measured and config.pose_only_mirror_branch \
                        and P_pred is not None:
                    o = with_mirror_branch(o, config.camera)
                if jump is not None and P_pred is not None:
                    o, held = self._without_jump_branches(o, spec.T_map_tag, T_pred, P_pred,
                                                          jump)
                    jumped.extend(held)
                    if not o.solutions:
                        rejected[RejectReason.BUNDLE_JUMP] += 1
                        continue
                choice = choose_branch(o, spec.T_map_tag, self._T_base_cam,
                                       T_pred if P_pred is not None else None, P_pred, config)
                if choice.mahalanobis_sq:
                    innovations.append(math.sqrt(min(choice.mahalanobis_sq)))
                if choice.T_map_base is None:
                    if choice.ambiguous:
                        rejected[RejectReason.AMBIGUOUS] += 1
                    elif not o.corners_measured:
                        rejected[RejectReason.FLIP_BRANCH] += 1
                    else:
                        rejected[RejectReason.MAHALANOBIS] += 1
                    if P_pred is not None:
                        # The reported pose (a jump's candidate), for _track_bundle_jump.
                        outliers.append(_PoseTag(
                            o, o.solutions[0].T_cam_tag, None, pose_innovation(
                                T_pred, base_pose_from_tag(spec.T_map_tag,
                                                           o.solutions[0].T_cam_tag,
                                                           self._T_base_cam)),
                            choice.sigmas))
                    continue
                if choice.index > 0:
                    flips += 1
                noise = robust_noise(gtsam.noiseModel.Diagonal.Sigmas(choice.sigmas),
                                     config.robust_kernel, config.robust_k)
                factor = gtsam.PriorFactorPose3(X(k), choice.T_map_base, noise)
                if not (self._corners and o.corners_measured):
                    pose_only.append(_PoseTag(o, o.solutions[choice.index].T_cam_tag, factor,
                                              pose_innovation(T_pred, choice.T_map_base)
                                              if P_pred is not None else np.zeros(6),
                                              choice.sigmas))
                else:
                    graph.add(factor)
        self._track_bundle_jump(t_s, jump, jumped, outliers,
                                len(pose_only) + len(outliers), P_pred)
        accepted += len(pose_only)
        self._add_pose_only_factors(k, pose_only, T_pred, P_pred, graph)
        return accepted, rejected, flips, innovations

    # ar_track_alvar's bundle jump reports every visible tag from one wrong camera pose
    # (the mirrored branch of one tag) for seconds. Its onset is clear (several tags
    # rejected, all agreeing on one offset from the prediction), but the offset then
    # shrinks while the prediction's covariance grows, so its tags soon pass their own
    # gates one by one and drag the estimate 30 cm away. So the jump is tracked as a
    # second hypothesis, its offset from the prediction, and any tag branch that fits it
    # better than the prediction is held back, until none does, the offset is no longer
    # significant, or it lasted longer than any singularity (then it is believed).

    def _current_jump(self, t_s: float) -> tuple[FloatArray, FloatArray] | None:
        limit = self._config.bundle_jump_max_s
        if self._jump is None or limit is None or t_s - self._jump[2] > limit:
            self._jump = None
            return None
        # The offset drifts as the mirrored camera slides with the boat.
        return self._jump[0], self._jump[1] + np.diag(_JUMP_DRIFT)

    def _without_jump_branches(self, o: TagObservation, T_map_tag: Pose3, T_pred: Pose3,
                               P_pred: FloatArray, jump: tuple[FloatArray, FloatArray]
                               ) -> tuple[TagObservation, list[_PoseTag]]:
        sigmas = pose_measurement_sigmas(o.range_m, o.size_m, o.viewing_angle_rad,
                                         self._config)
        R = np.diag(sigmas**2)
        S_jump, S_pred = jump[1] + R, P_pred + R
        # -2 log of the Gaussian likelihood ratio's normalisers (the jump's is wider)
        log_det = float(np.linalg.slogdet(S_jump)[1] - np.linalg.slogdet(S_pred)[1])
        keep, held = [], []
        for solution in o.solutions:
            e = pose_innovation(T_pred, base_pose_from_tag(T_map_tag, solution.T_cam_tag,
                                                           self._T_base_cam))
            r = e - jump[0]
            d2_jump = float(r @ np.linalg.solve(S_jump, r))
            # within the jump's gate and likelier under it than under the prediction:
            # r^T S_J^-1 r + log|S_J| < e^T S_P^-1 e + log|S_P|
            if d2_jump < _JUMP_AGREE_GATE and d2_jump + log_det < float(
                    e @ np.linalg.solve(S_pred, e)):
                held.append(_PoseTag(o, solution.T_cam_tag, None, e, sigmas))
            else:
                keep.append(solution)
        return replace(o, solutions=tuple(keep)), held

    def _track_bundle_jump(self, t_s: float, jump: tuple[FloatArray, FloatArray] | None,
                           jumped: list[_PoseTag], outliers: list[_PoseTag],
                           frame_tags: int, P_pred: FloatArray | None) -> None:
        config = self._config
        if config.bundle_jump_max_s is None or P_pred is None:
            self._jump = None
            return
        if jump is None:
            # Onset: most of the frame's pose-path tags rejected, agreeing on one offset
            # (a few noisy far tags failing their gates at once is not a jump).
            members = outliers if len(outliers) >= max(2, frame_tags / 2) else []
            onset = t_s
        else:
            members = jumped + [t for t in outliers if _fits(t, jump[0], jump[1])]
            onset = self._jump[2] if self._jump is not None else t_s
        fused = _fuse(members)
        if fused is None or (jump is None and not _agree(members, fused[0])) or \
                float(fused[0] @ np.linalg.solve(P_pred + fused[1], fused[0])) \
                <= config.mahalanobis_gate:
            self._jump = None
            return
        self._jump = (fused[0], fused[1], onset)

    def _add_pose_only_factors(self, k: int,
                               pose_only: list[_PoseTag],
                               T_pred: Pose3, P_pred: FloatArray | None, graph: Any) -> None:
        # Several accepted tags on the pose path: one multi-tag PnP on their corners
        # (measured, or synthesized from the chosen branches of pose-only tags)
        # constrains the frame far better than per-tag IPPE poses (a tag's rotation
        # noise barely moves its corners). Gated like a tag pose; the per-tag priors
        # are the fallback.
        config = self._config
        all_measured = all(t.observation.corners_measured for t in pose_only)
        if (config.pose_only_frame_pnp or all_measured) and len(pose_only) >= 2 \
                and P_pred is not None:
            solved = frame_pose_from_branches(
                [(t.observation, t.T_cam_tag) for t in pose_only], config)
            if solved is not None:
                frame, rms_px = solved
                # Corners that disagree (noisy detector poses) earn a looser prior.
                scale = max(1.0, rms_px / _FRAME_PNP_REFERENCE_PX)
                sigmas = np.array([_FRAME_PNP_SIGMA_RAD] * 3 + [_FRAME_PNP_SIGMA_M] * 3) * scale
                e = pose_innovation(T_pred, frame)
                # d^2 = e^T (P_pred + R)^-1 e
                d2 = float(e @ np.linalg.solve(P_pred + np.diag(sigmas**2), e))
                if d2 <= config.mahalanobis_gate:
                    noise = robust_noise(gtsam.noiseModel.Diagonal.Sigmas(sigmas),
                                         config.robust_kernel, config.robust_k)
                    graph.add(gtsam.PriorFactorPose3(X(k), frame, noise))
                    return
        for tag in pose_only:
            graph.add(tag.factor)

    def _predict_corners_px(self, obs: list[TagObservation],
                            T_map_cam: Pose3) -> dict[int, FloatArray]:
        # One vectorized projection for every known tag of the frame.
        ids = [o.tag_id for o in obs if o.tag_id in self._corners_map]
        if not ids:
            return {}
        points_map = np.concatenate([self._corners_map[i] for i in ids])
        R_map_cam = np.asarray(T_map_cam.rotation().matrix())
        # p_cam = R_map_cam^T (p_map - t_map_cam)
        points_cam = (points_map - np.asarray(T_map_cam.translation())) @ R_map_cam
        pixels = self._config.camera.project(points_cam)
        return {tag_id: pixels[4 * i: 4 * i + 4] for i, tag_id in enumerate(ids)}

    def _landmark_key(self, k: int, tag_id: int, corner: int) -> int:
        # Shared keys tie every pose in the window to one landmark (denser Bayes tree);
        # per-frame keys are leaves eliminated at once. Both are pinned by a tight prior.
        if self._config.shared_landmarks:
            return int(L(tag_id * 4 + corner))
        return int(L(k * _MAX_TAG_CORNERS + tag_id * 4 + corner))

    def _landmark_alive(self, key: int) -> bool:
        # The smoother drops keys whose timestamp fell behind (latest - lag) at the last
        # update; a landmark seen since then is still in the window.
        last = self._landmark_t_s.get(key)
        return last is not None and last >= self._prev_t_s - self._config.lag_s + 1e-6

    def _aided(self) -> bool:
        return self._last_imu is not None or self._odom is not None or bool(self._gps)

    def _blind_start(self, stamp_ns: int) -> Pose3:
        accel = self._R_base_imu @ np.mean(np.array(self._accel_recent), axis=0) \
            if self._accel_recent else None
        return blind_start_pose(stamp_ns, self._gps, accel, self._attitude, self._config)

    def _add_aiding_factors(self, k: int, stamp_ns: int, T_pred: Pose3, graph: Any) -> None:
        # A keyframe that odometry or GNSS aids is not dead reckoning: accepted for `lost`.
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

    def _add_boat_factors(self, k: int, stamp_ns: int, T_pred: Pose3, graph: Any) -> None:
        config = self._config
        self._add_aiding_factors(k, stamp_ns, T_pred, graph)
        if config.water_prior:
            graph.add(water_surface_prior(X(k), T_pred, config))
        if (self._imu_params is not None and config.lost_speed_sigma_mps is not None
                and k > 0 and self._lost_at(stamp_ns)):
            # Blind for a while: keep the IMU from running away; released on re-acquisition.
            graph.add(gtsam.PriorFactorVector(V(k), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(
                3, config.lost_speed_sigma_mps)))
        if config.fuse_truth and self._t0_ns is not None:
            while self._truth and self._truth[0].stamp_ns < stamp_ns - config.truth_max_dt_s * 1e9:
                self._truth.popleft()
            if self._truth and abs(self._truth[0].stamp_ns - stamp_ns) * 1e-9 \
                    <= config.truth_max_dt_s \
                    and truth_fused_at(stamp_ns, self._t0_ns, config.truth_fusion_segments_s):
                sigmas = np.array([config.truth_sigma_rad] * 3 + [config.truth_sigma_m] * 3)
                graph.add(gtsam.PriorFactorPose3(X(k), self._truth[0].T_map_base,
                                                 gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
                self._fused_truth_ns.append(stamp_ns)

    def _solve_and_report(self, stamp_ns: int, t_s: float, obs: list[TagObservation],
                          graph: Any, values: Any, stamps: dict[int, float], T_pred: Pose3,
                          start: float, initial: bool, dt_s: float = 0.0) -> UpdateReport:
        config = self._config
        k = self._k
        # Always gate against the prediction: the marginal covariance grows by itself
        # while no tag is accepted, so a lost filter widens its gate instead of
        # dropping it (a 2 s flip episode must not be let in after lost_after_s).
        P_pred = None if initial else self._P + _PREDICTION_GROWTH * dt_s
        accepted, rejected, flips, innovations = self._add_tag_factors(
            k, t_s, obs, T_pred, P_pred, graph, values, stamps)
        self._add_boat_factors(k, stamp_ns, T_pred, graph)
        key_stamps: Any = gtsam.FixedLagSmootherKeyTimestampMap()
        for key, stamp in stamps.items():
            key_stamps.insert((key, stamp))
        if self._batch_graph is not None and self._batch_values is not None:
            self._batch_graph.push_back(graph)
            self._batch_values.insert(values)
        try:
            if config.mode is Mode.SMOOTHER and not initial:
                self._write_out_leaving(t_s)
            self._smoother.update(graph, values, key_stamps)
            extra = config.extra_iterations if self._imu_params is not None \
                else max(1, config.extra_iterations)
            for _ in range(extra):
                self._smoother.update()
            pose = self._smoother.calculateEstimatePose3(X(k))
            if initial or k % config.covariance_every_frames == 0:
                self._P = np.asarray(self._smoother.marginalCovariance(X(k)), dtype=float)
            P = self._P
            if self._imu_params is not None:
                velocity = np.asarray(self._smoother.calculateEstimateVector(V(k)), dtype=float)
                self._bias = self._smoother.calculateEstimateConstantBias(B(k))
            else:
                velocity = np.zeros(3)
        except RuntimeError as exc:
            raise EstimatorError(f"smoother failed at frame {k} ({stamp_ns} ns): {exc}") from exc
        if accepted:
            self._last_accept_ns = stamp_ns
        self._prev2_t_s = self._prev_t_s
        self._prev_t_s = t_s
        self._prev_stamp_ns = stamp_ns
        self._prev_pose, self._pose = self._pose, pose
        if self._prev_pose is None:
            self._prev_pose = pose
        if self._imu_params is not None:
            self._nav = gtsam.NavState(pose, velocity)
            self._pim = gtsam.PreintegratedCombinedMeasurements(self._imu_params, self._bias)
            self._imu_stamp_ns = stamp_ns
        self._online_ns.append(stamp_ns)
        self._online_poses.append(pose)
        if config.mode is Mode.SMOOTHER:
            self._window.append((k, stamp_ns, t_s))
        lost = self._lost_at(stamp_ns)
        estimate = StateEstimate(stamp_ns, pose, velocity, self._body_rate(), P, lost)
        ms = (time.perf_counter() - start) * 1e3
        return UpdateReport(
            stamp_ns, ms, accepted, reasons_tuple(rejected), flips,
            float(np.mean(innovations)) if innovations else float("nan"),
            float(np.max(innovations)) if innovations else float("nan"),
            lost, np.diag(P).copy(), estimate)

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
        if self._pim is None or self._nav is None or self._imu_stamp_ns is None:
            return StateEstimate(self._prev_stamp_ns, self._pose, np.zeros(3),
                                 np.zeros(3), self._P, lost)
        nav = self._pim.predict(self._nav, self._bias)
        return StateEstimate(self._imu_stamp_ns, nav.pose(), np.asarray(nav.velocity()),
                             self._body_rate(), self._P, lost)

    def finish(self) -> Trajectory:
        """Return the causal per-frame trajectory (ONLINE) or the smoothed one (SMOOTHER)."""
        if self._config.mode is Mode.ONLINE or self._k < 0:
            return Trajectory.from_poses(self._online_ns, self._online_poses)
        if self._batch_graph is not None and self._batch_values is not None:
            return self._batch_solution()
        for key_index, key_ns, _ in self._window:
            self._smoothed[key_index] = (key_ns, self._smoother.calculateEstimatePose3(
                X(key_index)))
        self._window.clear()
        items = [self._smoothed[i] for i in sorted(self._smoothed)]
        return Trajectory.from_poses([s for s, _ in items], [p for _, p in items])

    def _batch_solution(self) -> Trajectory:
        # Start the whole-run optimisation from the causal estimates, not the predictions.
        initial = gtsam.Values(self._batch_values)
        for i, pose in enumerate(self._online_poses):
            initial.update(X(i), pose)
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(20)
        result = gtsam.LevenbergMarquardtOptimizer(self._batch_graph, initial, params).optimize()
        poses = [result.atPose3(X(i)) for i in range(self._k + 1)]
        return Trajectory.from_poses(self._online_ns, poses)
