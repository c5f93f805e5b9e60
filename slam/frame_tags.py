"""One camera frame's tags into factors: which path each tag takes, and why.

A tag with measured corners enters as corner projection factors (`slam.corner_tags`),
gated on its reprojection. A pose-only (ar_track_alvar) tag is a pose plus the corners
synthesized from it, and what a planar flip does and does not change decides its path:
a flipped pose turns the tag's normal but reprojects to nearly the corners the other
branch does. So the corners enter as corner factors, with a noise measured from the data
(`PoseOnlyCornerNoise`: per-corner spread and a common shift of the whole tag), and the
rotation only as a robust prior of whichever branch (reported or mirrored) the prediction
admits. A flip then costs the tag nothing, and the boat's rotation comes from the IMU
and the other tags.

- reported per tag (each tag its own PnP / IPPE): straight to the corners.
- reported as a bundle (one camera pose for every tag: ar_track_alvar's MultiMarker),
  the whole camera jumps, every tag's corners with it, so a frame of several tags goes
  through the pose path (`slam.pose_tags`) and its bundle-jump hypothesis
  (`slam.bundle_jump`) first; the tags it keeps (or finds ambiguous) then enter the same
  way, behind a chi-square gate on their corners. A lone tag is a per-tag report.

Which of the two a recording is comes from the data: a frame whose pose-only tags all
imply one identical camera pose is a bundle frame (independent PnPs on noisy corners
never agree to a micrometre); once one is seen the source is taken as bundled.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from slam.bundle_jump import BundleJump, PoseTag, active_jump, next_jump
from slam.config import EstimatorConfig
from slam.corner_tags import CornerLandmarks, corner_rms_px, predict_corners_px
from slam.factors import (
    POSE_ONLY_INIT_FACTOR,
    choose_branch,
    corner_gate_px,
    corner_noise,
    pnp_base_pose,
    prediction_sigmas,
    robust_noise,
    with_mirror_branch,
)
from slam.health import RejectReason
from slam.pose_tags import FrameTally, add_pose_only_factors, add_pose_tag
from slam.tag_position import add_tag_position, mirror_witness
from tags.types import FloatArray, Pose3, TagObservation, TagPoseSolution

__all__ = ["FrameContext", "add_frame_tags", "is_bundle_frame"]

# Implied camera poses of one bundle frame agree to float precision; independent PnPs
# on noisy corners differ by millimetres at least (m, rad).
_BUNDLE_AGREE_M = 1.0e-5
_BUNDLE_AGREE_RAD = 1.0e-5
# The synthesized corners' noise is the detector's pose noise seen in pixels, which no
# configuration knows: a per-tag PnP on noisy corners moves each corner on its own (a
# few tenths of a pixel near, pixels far); a detector with centimetres of position noise
# moves all four together. Independent corner factors would count a common shift four
# times, so a tag's sigma is the larger of the per-corner spread and twice the shift's
# (4 corners of sigma s then carry the shift's information: s^2 / 4 = var(shift)). Both
# are measured on the post-fit corner residuals of recent accepted tags, as power laws
# of the tag's apparent side (log-log least squares), inflated for what the fit
# absorbed, once there are enough; `pose_only_corner_sigma_px` until then.
# chi2(8) 99.9 %: a bundle tag's four corners against the prediction.
_CORNER_GATE_CHI2_8 = 26.12
_FIT_TAGS = 300
_FIT_MIN_TAGS = 30
_FIT_INFLATION = 1.2
_FIT_SIGMA_RANGE_PX = (0.2, 30.0)
# Mean of log(chi2_k / k): k = 2 (the shift), about 6 (the spread of four corners).
_LOG_CHI2_2 = -0.577
_LOG_CHI2_6 = -0.18


def side_px(observation: TagObservation) -> float:
    """Return the mean side of a tag's corner quadrilateral, px."""
    corners = np.asarray(observation.corners_px, dtype=float)
    return float(np.mean(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)))


class PoseOnlyCornerNoise:
    """The measured pixel noise of pose-only tags' synthesized corners (see above).

    Args:
        initial_sigma_px: the sigma until enough tags were measured, px.
    """

    def __init__(self, initial_sigma_px: float) -> None:
        self._initial_sigma_px = initial_sigma_px
        # Per accepted tag: log side px, log |mean residual|^2, log spread px^2.
        self._samples: deque[tuple[float, float, float]] = deque(maxlen=_FIT_TAGS)
        self._fit: tuple[FloatArray, FloatArray] | None = None

    def add(self, side: float, residual_px: FloatArray) -> None:
        """Add one accepted tag's 4x2 post-fit corner residual, px."""
        shift = residual_px.mean(axis=0)
        spread = float(np.mean(np.sum((residual_px - shift)**2, axis=1)))
        self._samples.append((math.log(max(side, 1.0)), math.log(float(shift @ shift) + 1e-6),
                              math.log(spread + 1e-6)))

    def refit(self) -> None:
        """Refit both power laws on the recent samples."""
        if len(self._samples) < _FIT_MIN_TAGS:
            return
        data = np.asarray(self._samples)
        design = np.column_stack([np.ones(len(data)), data[:, 0]])
        coefficients = np.linalg.lstsq(design, data[:, 1:], rcond=None)[0]
        # The exponents stay physical: noise may not grow with the tag's size much.
        coefficients[1] = np.clip(coefficients[1], -4.0, 1.0)
        self._fit = coefficients[0], coefficients[1]  # intercepts, exponents

    def sigma_px(self, side: float) -> float:
        """Return the corner sigma of a tag of this apparent side, px."""
        if self._fit is None:
            return self._initial_sigma_px
        return self.sigmas_px(side)[0]

    def shift_sigma_m(self, side: float, range_m: float, focal_px: float) -> float | None:
        """Return the sigma of the tag's common shift, m (None before the first fit)."""
        if self._fit is None:
            return None
        # a lateral shift of s_m px at range r is s_m r / f metres
        return max(self.sigmas_px(side)[1] * range_m / focal_px, 1e-4)

    def sigmas_px(self, side: float) -> tuple[float, float]:
        """Return the per-corner and the common-shift sigma of a tag, px (fit inflated)."""
        assert self._fit is not None
        log_side = math.log(max(side, 1.0))
        shift_log, spread_log = self._fit[0] + self._fit[1] * log_side
        # |m|^2 ~ s_m^2 chi2(2); spread ~ (3/4) s^2 (2 chi2_6 / 6)
        sigma_shift = math.sqrt(math.exp(shift_log - _LOG_CHI2_2) / 2.0)
        sigma_corner = math.sqrt(math.exp(spread_log - _LOG_CHI2_6) / 1.5)
        return (float(np.clip(sigma_corner * _FIT_INFLATION, *_FIT_SIGMA_RANGE_PX)),
                float(np.clip(sigma_shift * _FIT_INFLATION, *_FIT_SIGMA_RANGE_PX)))


def is_bundle_frame(observations: list[TagObservation], config: EstimatorConfig) -> bool:
    """Return True if >= 2 known pose-only tags all imply one identical camera pose.

    T_map_cam = T_map_tag T_cam_tag^-1 per tag; a bundle reports every tag from one.
    """
    cameras = []
    for o in observations:
        spec = config.layout.get(o.tag_id)
        if spec is not None and not o.corners_measured and o.solutions:
            cameras.append(spec.T_map_tag.compose(o.solutions[0].T_cam_tag.inverse()))
    if len(cameras) < 2:
        return False
    first = cameras[0]
    for other in cameras[1:]:
        delta = first.between(other)
        if float(np.linalg.norm(delta.translation())) > _BUNDLE_AGREE_M or \
                float(np.linalg.norm(gtsam.Rot3.Logmap(delta.rotation()))) > _BUNDLE_AGREE_RAD:
            return False
    return True


class FrameContext:
    """The estimator state the tag paths read and the little they keep between frames.

    Args:
        config: settings.
        corner_landmarks: the corner path (measured corners, and pose-only corners).
        T_base_cam: camera optical frame in base_link.
        with_pose_factors: tags with measured corners also enter as pose priors.
    """

    def __init__(self, config: EstimatorConfig, corner_landmarks: CornerLandmarks | None,
                 T_base_cam: Pose3, with_pose_factors: bool) -> None:
        self.config = config
        self.corner_landmarks = corner_landmarks
        self.T_base_cam = T_base_cam
        self.with_pose_factors = with_pose_factors
        self.focal_px = float(config.camera.K[0, 0])
        self.jump: BundleJump | None = None
        self.bundled = False
        # The tracked jump outlasted `bundle_jump_max_s` this frame (it is the truth).
        self.jump_believed = False
        # When the estimator last (re)started, s since the first keyframe.
        self.start_s = 0.0
        self.noise = PoseOnlyCornerNoise(config.pose_only_corner_sigma_px)
        self._pending: list[TagObservation] = []

    def reset(self) -> None:
        """Forget the tracked jump and the window's landmarks (smoother restarted)."""
        self.jump = None
        if self.corner_landmarks is not None:
            self.corner_landmarks.reset()

    def accepted_pose_only(self, observation: TagObservation) -> None:
        """Remember a pose-only tag that entered as corners, for `observe_fit`."""
        self._pending.append(observation)

    def observe_fit(self, T_map_base: Pose3) -> None:
        """Measure this frame's accepted pose-only corners against the solved pose."""
        if self.corner_landmarks is None or not self._pending:
            self._pending.clear()
            return
        predicted = predict_corners_px(self._pending, self.corner_landmarks.corners_map,
                                       T_map_base.compose(self.T_base_cam), self.config.camera)
        for o in self._pending:
            residual = np.asarray(o.corners_px, dtype=float) - predicted[o.tag_id]
            if np.all(np.isfinite(residual)):
                self.noise.add(side_px(o), residual)
        self._pending.clear()
        self.noise.refit()

    def mirror_witness(self, obs: list[TagObservation], T_pred: Pose3,
                       P_pred: FloatArray) -> bool:
        """Return `slam.tag_position.mirror_witness` of a frame, with this rig's camera."""
        return mirror_witness(obs, T_pred, P_pred, self.T_base_cam, self.focal_px, self.config)

    def believed_jump_restart(self, observations: list[TagObservation]) -> Pose3 | None:
        """Return the frame's PnP T_map_base if a tracked jump was believed this frame.

        A "jump" that outlasted any singularity was the estimate's error (e.g. a start
        on a jumped bundle): the estimator restarts from the frame's own PnP.
        """
        if not self.jump_believed:
            return None
        solved = pnp_base_pose(observations, self.config)
        if solved is None or solved[1] > self.config.init_max_rms_px * POSE_ONLY_INIT_FACTOR:
            return None
        return solved[0]

    def pose_only_corners(self, observation: TagObservation, P_pred: FloatArray | None,
                          as_bundle: bool) -> bool:
        """Return True if a pose-only tag enters as its synthesized corners directly."""
        return (self.config.pose_only_corners and not as_bundle and P_pred is not None
                and self.corner_landmarks is not None and not observation.corners_measured)


def add_rotation_prior(k: int, observation: TagObservation, T_map_tag: Pose3,
                       T_base_cam: Pose3, T_pred: Pose3, P_pred: FloatArray,
                       config: EstimatorConfig, graph: Any, tally: FrameTally,
                       mirror: bool = True) -> None:
    """Add a pose-only tag's rotation, of whichever branch the prediction admits, robustly.

    Its corners already entered; the reported branch and its mirror are offered to the
    gate (a max-mixture decided by the prediction), and the one that passes adds only
    its rotation (translation sigmas 1 km). None passing costs the tag nothing.
    """
    mirrored = with_mirror_branch(observation, config.camera) \
        if config.pose_only_mirror_branch and mirror else observation
    choice = choose_branch(mirrored, T_map_tag, T_base_cam, T_pred, P_pred, config)
    if choice.T_map_base is None or config.pose_only_rotation_scale is None:
        return
    tally.flips += choice.index > 0
    sigmas = np.concatenate([choice.sigmas[:3] * config.pose_only_rotation_scale,
                             np.full(3, 1.0e3)])
    graph.add(gtsam.PriorFactorPose3(X(k), choice.T_map_base, robust_noise(
        gtsam.noiseModel.Diagonal.Sigmas(sigmas), config.robust_kernel, config.robust_k)))


def _hold_out_the_jumped_camera(tally: FrameTally) -> None:
    """Keep only the mirrored reference of a bundle frame whose mirror branch was chosen.

    A bundle report is one camera, and a bundle jump is that camera moved to the one
    its reference tag's mirrored branch implies. When the prediction rules out a tag's
    reported branch and admits its mirror, that tag is the reference and every other
    tag of the frame was reported from the jumped camera: those are held out (as the
    jump's candidates), the reference's mirror (the true camera) kept.
    """
    if not any(t.mirrored for t in tally.pose_only):
        return
    for t in tally.pose_only:
        if not t.mirrored:
            tally.reject(RejectReason.BUNDLE_JUMP, t.observation.tag_id)
            tally.outliers.append(replace(t, factor=None))
    tally.pose_only = [t for t in tally.pose_only if t.mirrored]


def _add_bundle_corners(context: FrameContext, k: int, t_s: float, prev_t_s: float,
                        predicted_px: dict[int, FloatArray], T_pred: Pose3,
                        P_pred: FloatArray, ambiguous: list[PoseTag], graph: Any,
                        values: Any, stamps: dict[int, float], tally: FrameTally) -> None:
    """Add the corners of a bundle frame's tags the pose path accepted (or found ambiguous).

    The pose path chose (and held back a jump's branches); what enters is what enters
    for per-tag reports: the corners, and the chosen branch's rotation. The pose path's
    IPPE-style gate is loose for far tags and the corners are tight, so they face their
    own chi-square gate first.
    """
    config = context.config
    assert context.corner_landmarks is not None
    s_rot2 = float(np.max(np.diag(P_pred)[:3]))
    s_t2 = float(np.max(np.diag(P_pred)[3:]))
    tally.accepted -= len(tally.pose_only)
    for tag in tally.pose_only + ambiguous:
        o = tag.observation
        sigma_px = context.noise.sigma_px(side_px(o))
        rms = corner_rms_px(predicted_px[o.tag_id], o.corners_px)
        # d^2 = sum of 8 squared residuals / (s_px^2 + f^2 (s_rot^2 + s_t^2 / r^2))
        variance = sigma_px**2 + context.focal_px**2 * (
            s_rot2 + s_t2 / max(o.range_m, 0.1)**2)
        if 4.0 * rms**2 / variance > _CORNER_GATE_CHI2_8:
            tally.reject(RejectReason.AMBIGUOUS if tag.factor is None
                         else RejectReason.REPROJECTION, o.tag_id)
            continue
        context.corner_landmarks.add(k, t_s, prev_t_s, o, graph, values, stamps, corner_noise(
            sigma_px, config.robust_kernel, config.robust_k), context.noise.shift_sigma_m(
                side_px(o), o.range_m, context.focal_px))
        context.accepted_pose_only(o)
        tally.accepted += 1
        spec = config.layout.get(o.tag_id)
        if tag.factor is not None and spec is not None:
            add_rotation_prior(k, replace(o, solutions=(TagPoseSolution(tag.T_cam_tag, 0.0),)),
                               spec.T_map_tag, context.T_base_cam, T_pred, P_pred, config,
                               graph, FrameTally(), mirror=False)


def add_frame_tags(context: FrameContext, k: int, t_s: float, prev_t_s: float,
                   obs: list[TagObservation], T_pred: Pose3, P_pred: FloatArray | None,
                   graph: Any, values: Any, stamps: dict[int, float]) -> FrameTally:
    """Gate every tag of one frame and add its factors at keyframe k.

    Args:
        context: estimator state (landmarks, the tracked jump, the bundle flag).
        k, t_s: keyframe index and time, s.
        prev_t_s: the previous keyframe's time, s.
        obs: the frame's tags.
        T_pred, P_pred: predicted T_map_base and its 6x6 covariance (None: initialising).
        graph, values, stamps: the frame's new factors, values and key times.

    Returns:
        What the frame's tags did.
    """
    config = context.config
    tally = FrameTally()
    landmarks = context.corner_landmarks
    context.bundled = context.bundled or is_bundle_frame(obs, config)
    jump = active_jump(context.jump, t_s, config.bundle_jump_max_s)
    context.jump_believed = context.jump is not None and jump is None
    # A lone tag of a bundled source is a per-tag report (its mirrored branch is the
    # jump), so its corners hold even while a jump is tracked.
    ambiguous: list[PoseTag] = []
    pose_only_tags = sum(not o.corners_measured and o.tag_id in config.layout for o in obs)
    as_bundle = context.bundled and pose_only_tags > 1
    sigmas = None if P_pred is None else prediction_sigmas(P_pred)
    predicted_px = {} if landmarks is None else predict_corners_px(
        obs, landmarks.corners_map, T_pred.compose(context.T_base_cam), config.camera)
    for o in obs:
        spec = config.layout.get(o.tag_id)
        if spec is None:
            tally.reject(RejectReason.UNKNOWN_TAG, o.tag_id)
            continue
        if o.viewing_angle_rad > config.max_viewing_angle_rad:
            tally.reject(RejectReason.VIEW_ANGLE, o.tag_id)
            continue
        pose_only_corners = context.pose_only_corners(o, P_pred, as_bundle)
        if config.pose_only_position and not o.corners_measured and P_pred is not None \
                and not pose_only_corners:
            add_tag_position(k, t_s, o, spec.T_map_tag, context.T_base_cam, context.focal_px,
                             T_pred, P_pred, config, graph, values, stamps, tally)
            continue
        if landmarks is not None and (o.corners_measured or pose_only_corners):
            rms = corner_rms_px(predicted_px[o.tag_id], o.corners_px)
            sigma_px = config.corner_sigma_px if o.corners_measured \
                else context.noise.sigma_px(side_px(o))
            tally.innovations.append(rms / sigma_px)
            if sigmas is not None and rms > corner_gate_px(
                    config.corner_gate_px, sigmas, o.range_m, context.focal_px):
                tally.reject(RejectReason.REPROJECTION, o.tag_id)
                continue
            landmarks.add(k, t_s, prev_t_s, o, graph, values, stamps,
                          None if o.corners_measured else corner_noise(
                              sigma_px, config.robust_kernel, config.robust_k),
                          None if o.corners_measured else context.noise.shift_sigma_m(
                              side_px(o), o.range_m, context.focal_px))
            tally.accepted += 1
            if pose_only_corners and P_pred is not None:
                context.accepted_pose_only(o)
                add_rotation_prior(k, o, spec.T_map_tag, context.T_base_cam, T_pred, P_pred,
                                   config, graph, tally)
                continue
        if context.with_pose_factors or not o.corners_measured:
            add_pose_tag(k, o, spec.T_map_tag, context.T_base_cam, T_pred, P_pred, jump,
                         landmarks is not None and o.corners_measured, config, graph, tally)
            if as_bundle and tally.rejected_ids and tally.rejected_ids[-1] == o.tag_id \
                    and tally.rejected[RejectReason.AMBIGUOUS] and P_pred is not None \
                    and tally.outliers and tally.outliers[-1].observation.tag_id == o.tag_id:
                # Both branches fit: the rotation is unknown, the corners are not.
                tally.rejected[RejectReason.AMBIGUOUS] -= 1
                tally.rejected_ids.pop()
                ambiguous.append(tally.outliers.pop())
    if P_pred is None:
        context.start_s = t_s
    elif as_bundle and t_s - context.start_s > (config.bundle_jump_max_s or 0.0):
        # A start may itself be on a jump (its frames are then the mirror of the truth's)
        # until it has outlasted one.
        _hold_out_the_jumped_camera(tally)
    context.jump = next_jump(context.jump, t_s, jump, tally.jumped, tally.outliers,
                             len(tally.pose_only) + len(tally.outliers), P_pred, config)
    tally.accepted += len(tally.pose_only)
    if as_bundle and config.pose_only_corners and config.bundle_corners \
            and landmarks is not None and P_pred is not None:
        _add_bundle_corners(context, k, t_s, prev_t_s, predicted_px, T_pred, P_pred,
                            ambiguous, graph, values, stamps, tally)
        return tally
    add_pose_only_factors(k, tally.pose_only, T_pred, P_pred, config, graph)
    return tally
