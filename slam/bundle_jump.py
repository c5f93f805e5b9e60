"""Tracking an ar_track_alvar bundle jump as a second hypothesis: pure functions.

ar_track_alvar's bundle jump reports every visible tag from one wrong camera pose (the
mirrored branch of one tag) for seconds. Its onset is clear (several tags rejected, all
agreeing on one offset from the prediction), but the offset then shrinks while the
prediction's covariance grows, so its tags soon pass their own gates one by one and drag
the estimate 30 cm away. So the jump is tracked as a second hypothesis, its offset from
the prediction, and any tag branch that fits it better than the prediction is held back,
until none does, the offset is no longer significant, or it lasted longer than any
singularity (then it is believed).

Innovations are gtsam tangent vectors (rot rad x3, trans m x3) of a tag's implied
T_map_base from the predicted one (`slam.factors.pose_innovation`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from slam.config import EstimatorConfig
from slam.factors import base_pose_from_tag, pose_innovation, pose_measurement_sigmas
from tags.types import FloatArray, Pose3, TagObservation

__all__ = ["BundleJump", "PoseTag", "active_jump", "hold_back_jump_branches", "next_jump"]

# How far a bundle jump's offset may move between frames (rot rad^2, trans m^2): the
# mirrored camera slides with the boat (tools.sim: 10 cm and 3 deg per 0.2 s at most).
_JUMP_DRIFT = np.array([0.05**2] * 3 + [0.1**2] * 3)
# chi2(6) 99.9 %: the onset's rejected tags must all agree on one offset.
_JUMP_AGREE_GATE = 22.46


@dataclass(frozen=True)
class PoseTag:
    """A pose-path tag branch: accepted (with its factor) or a bundle jump's evidence.

    Attributes:
        observation: the tag.
        T_cam_tag: the chosen (or reported) branch.
        factor: its robust PriorFactorPose3, None for a rejected or held-back tag.
        innovation: pose_innovation(T_pred, its T_map_base), 6-vector.
        sigmas: its 6 measurement sigmas (rot rad, trans m).
        mirrored: the chosen branch is not the reported one (its mirror, for pose-only).
    """

    observation: TagObservation
    T_cam_tag: Pose3
    factor: Any
    innovation: FloatArray
    sigmas: FloatArray
    mirrored: bool = False


@dataclass(frozen=True)
class BundleJump:
    """A tracked jump: its offset from the prediction, that offset's covariance, onset.

    Attributes:
        offset: tangent offset of the jumped pose from the prediction, 6-vector.
        offset_cov: its 6x6 covariance.
        onset_s: when the jump began, s since the first keyframe.
    """

    offset: FloatArray
    offset_cov: FloatArray
    onset_s: float


def fused_innovation(tags: list[PoseTag]) -> tuple[FloatArray, FloatArray] | None:
    """Return the information-weighted mean of tags' innovations and its covariance."""
    if not tags:
        return None
    info = [np.diag(1.0 / t.sigmas**2) for t in tags]
    cov: FloatArray = np.asarray(np.linalg.inv(sum(info)), dtype=float)
    # e = (sum Sigma_i^-1)^-1 sum Sigma_i^-1 e_i
    return cov @ sum(w @ t.innovation for w, t in zip(info, tags, strict=True)), cov


def _fits(tag: PoseTag, mean: FloatArray, cov: FloatArray) -> bool:
    """Return True if a tag's innovation is within the chi2(6) gate of (mean, cov)."""
    r = tag.innovation - mean
    return float(r @ np.linalg.solve(cov + np.diag(tag.sigmas**2), r)) <= _JUMP_AGREE_GATE


def _agree(tags: list[PoseTag], mean: FloatArray) -> bool:
    """Return True if every tag's innovation is within the chi2(6) gate of `mean`."""
    return all(float(((t.innovation - mean) / t.sigmas) @ ((t.innovation - mean) / t.sigmas))
               <= _JUMP_AGREE_GATE for t in tags)


def active_jump(jump: BundleJump | None, t_s: float,
                max_s: float | None) -> tuple[FloatArray, FloatArray] | None:
    """Return the jump's (offset, covariance) for a frame at t_s, or None if none is live.

    Args:
        jump: the tracked jump.
        t_s: frame time, s since the first keyframe.
        max_s: longest a jump is held (then believed), s; None disables tracking.
    """
    if jump is None or max_s is None or t_s - jump.onset_s > max_s:
        return None
    # The offset drifts as the mirrored camera slides with the boat.
    return jump.offset, jump.offset_cov + np.diag(_JUMP_DRIFT)


def hold_back_jump_branches(observation: TagObservation, T_map_tag: Pose3, T_base_cam: Pose3,
                            T_pred: Pose3, P_pred: FloatArray,
                            jump: tuple[FloatArray, FloatArray], config: EstimatorConfig
                            ) -> tuple[TagObservation, list[PoseTag]]:
    """Split a tag's branches into those kept and those that fit the jump better.

    Args:
        observation: the tag.
        T_map_tag: its surveyed pose.
        T_base_cam: camera optical frame in base_link.
        T_pred: predicted T_map_base.
        P_pred: 6x6 prediction covariance.
        jump: (offset, covariance) from `active_jump`.
        config: noise settings.

    Returns:
        The observation with only the kept branches, and the held-back branches.
    """
    sigmas = pose_measurement_sigmas(observation.range_m, observation.size_m,
                                     observation.viewing_angle_rad, config)
    measurement_cov = np.diag(sigmas**2)
    S_jump, S_pred = jump[1] + measurement_cov, P_pred + measurement_cov
    # -2 log of the Gaussian likelihood ratio's normalisers (the jump's is wider)
    log_det = float(np.linalg.slogdet(S_jump)[1] - np.linalg.slogdet(S_pred)[1])
    keep, held = [], []
    for solution in observation.solutions:
        e = pose_innovation(T_pred, base_pose_from_tag(T_map_tag, solution.T_cam_tag,
                                                       T_base_cam))
        r = e - jump[0]
        d2_jump = float(r @ np.linalg.solve(S_jump, r))
        # within the jump's gate and likelier under it than under the prediction:
        # r^T S_J^-1 r + log|S_J| < e^T S_P^-1 e + log|S_P|
        if d2_jump < _JUMP_AGREE_GATE and d2_jump + log_det < float(
                e @ np.linalg.solve(S_pred, e)):
            held.append(PoseTag(observation, solution.T_cam_tag, None, e, sigmas))
        else:
            keep.append(solution)
    return replace(observation, solutions=tuple(keep)), held


def next_jump(previous: BundleJump | None, t_s: float,
              jump: tuple[FloatArray, FloatArray] | None, jumped: list[PoseTag],
              outliers: list[PoseTag], frame_tags: int, P_pred: FloatArray | None,
              config: EstimatorConfig) -> BundleJump | None:
    """Return the jump to track after this frame (a new onset, an update, or None).

    Args:
        previous: the jump tracked before this frame.
        t_s: frame time, s.
        jump: what `active_jump` gave for this frame.
        jumped: branches held back as the jump's this frame.
        outliers: reported branches of this frame's rejected pose-path tags.
        frame_tags: pose-path tags of the frame (accepted + rejected).
        P_pred: 6x6 prediction covariance, None at initialisation.
        config: `bundle_jump_max_s` and `mahalanobis_gate`.
    """
    if config.bundle_jump_max_s is None or P_pred is None:
        return None
    if jump is None:
        # Onset: most of the frame's pose-path tags rejected, agreeing on one offset
        # (a few noisy far tags failing their gates at once is not a jump).
        members = outliers if len(outliers) >= max(2, frame_tags / 2) else []
        onset_s = t_s
    else:
        members = jumped + [t for t in outliers if _fits(t, jump[0], jump[1])]
        onset_s = previous.onset_s if previous is not None else t_s
    fused = fused_innovation(members)
    if fused is None or (jump is None and not _agree(members, fused[0])) or \
            float(fused[0] @ np.linalg.solve(P_pred + fused[1], fused[0])) \
            <= config.mahalanobis_gate:
        return None
    return BundleJump(fused[0], fused[1], onset_s)
