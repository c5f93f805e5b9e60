"""The pose path of the tag factors: IPPE branches gated against the prediction, the
mirrored branch of pose-only (ar_track_alvar) tags, bundle-jump hold-back, and the one
multi-tag PnP prior per frame. Pure functions; the estimator owns the graph and state.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from slam.bundle_jump import PoseTag, hold_back_jump_branches
from slam.config import EstimatorConfig
from slam.factors import (
    base_pose_from_tag,
    choose_branch,
    frame_pose_from_branches,
    pose_innovation,
    robust_noise,
    with_mirror_branch,
)
from slam.health import RejectReason
from tags.types import FloatArray, Pose3, TagObservation

__all__ = ["FRAME_PNP_SIGMA_M", "FRAME_PNP_SIGMA_RAD", "FrameTally", "add_pose_only_factors",
           "add_pose_tag", "seen_by_tags"]

# Noise of the frame pose from a multi-tag PnP on pose-only tags (rad, m).
FRAME_PNP_SIGMA_RAD = 0.01
FRAME_PNP_SIGMA_M = 0.01
# PnP RMS error up to which those sigmas hold; beyond, they grow in proportion, px.
_FRAME_PNP_REFERENCE_PX = 1.0


@dataclass
class FrameTally:
    """What one frame's tags did, filled in by the corner and pose paths.

    Attributes:
        accepted: tags used so far (pose-only tags are counted when added).
        rejected: count per reason.
        flips: accepted tags whose second IPPE branch was used.
        innovations: normalized innovation of each gated tag, sigmas.
        pose_only: accepted tags whose pose enters through `add_pose_only_factors`.
        outliers: reported branches of rejected pose-path tags (a jump's candidates).
        jumped: branches held back as a tracked bundle jump's.
        rejected_ids: the tag id of every rejection, in order.
    """

    accepted: int = 0
    rejected: Counter[RejectReason] = field(default_factory=Counter)
    flips: int = 0
    innovations: list[float] = field(default_factory=list)
    pose_only: list[PoseTag] = field(default_factory=list)
    outliers: list[PoseTag] = field(default_factory=list)
    jumped: list[PoseTag] = field(default_factory=list)
    rejected_ids: list[int] = field(default_factory=list)

    def reject(self, reason: RejectReason, tag_id: int) -> None:
        """Count one rejected tag."""
        self.rejected[reason] += 1
        self.rejected_ids.append(tag_id)


def seen_by_tags(tally: FrameTally, max_sigma_m: float) -> bool:
    """Return whether a frame's accepted tags pin the position (it counts for `lost`).

    Corner tags and two or more pose-path tags do (a multi-tag PnP); a lone pose-only
    tag does only if its translation sigma is within `max_sigma_m`: an 8 cm tag at
    1.5 m (sigma 0.17 m) left fg dead reckoning 2 m off while it counted as seen.
    """
    if tally.accepted == 0:
        return False
    if tally.accepted > len(tally.pose_only) or len(tally.pose_only) >= 2:
        return True
    return min(float(np.min(t.sigmas[3:])) for t in tally.pose_only) <= max_sigma_m


def add_pose_tag(k: int, observation: TagObservation, T_map_tag: Pose3, T_base_cam: Pose3,
                 T_pred: Pose3, P_pred: FloatArray | None,
                 jump: tuple[FloatArray, FloatArray] | None, corners_in_graph: bool,
                 config: EstimatorConfig, graph: Any, tally: FrameTally) -> None:
    """Gate one tag's IPPE branches and add its pose prior (or defer it, or reject it).

    Args:
        k: keyframe index (key X(k)).
        observation: the tag.
        T_map_tag: its surveyed pose.
        T_base_cam: camera optical frame in base_link.
        T_pred: predicted T_map_base.
        P_pred: 6x6 prediction covariance, None at initialisation (no gating).
        jump: a live bundle jump's (offset, covariance), or None.
        corners_in_graph: the tag's corners already entered as projection factors; its
            pose prior then goes straight into the graph, otherwise it is deferred to
            `add_pose_only_factors` (tally.pose_only).
        config: gating and noise settings.
        graph: the frame's new factors.
        tally: the frame's counts, updated.
    """
    o = observation
    if not o.corners_measured and config.pose_only_mirror_branch and P_pred is not None:
        o = with_mirror_branch(o, config.camera)
    if jump is not None and P_pred is not None:
        o, held = hold_back_jump_branches(o, T_map_tag, T_base_cam, T_pred, P_pred, jump,
                                          config)
        tally.jumped.extend(held)
        if not o.solutions:
            tally.reject(RejectReason.BUNDLE_JUMP, o.tag_id)
            return
    choice = choose_branch(o, T_map_tag, T_base_cam,
                           T_pred if P_pred is not None else None, P_pred, config)
    if choice.mahalanobis_sq:
        tally.innovations.append(math.sqrt(min(choice.mahalanobis_sq)))
    if choice.T_map_base is None:
        if choice.ambiguous:
            tally.reject(RejectReason.AMBIGUOUS, o.tag_id)
        elif not o.corners_measured:
            tally.reject(RejectReason.FLIP_BRANCH, o.tag_id)
        else:
            tally.reject(RejectReason.MAHALANOBIS, o.tag_id)
        if P_pred is not None:
            # The reported pose (a jump's candidate), for slam.bundle_jump.next_jump.
            reported = o.solutions[0].T_cam_tag
            tally.outliers.append(PoseTag(
                o, reported, None,
                pose_innovation(T_pred, base_pose_from_tag(T_map_tag, reported, T_base_cam)),
                choice.sigmas))
        return
    if choice.index > 0:
        tally.flips += 1
    noise = robust_noise(gtsam.noiseModel.Diagonal.Sigmas(choice.sigmas),
                         config.robust_kernel, config.robust_k)
    factor = gtsam.PriorFactorPose3(X(k), choice.T_map_base, noise)
    if corners_in_graph:
        graph.add(factor)
        return
    tally.pose_only.append(PoseTag(o, o.solutions[choice.index].T_cam_tag, factor,
                                   pose_innovation(T_pred, choice.T_map_base)
                                   if P_pred is not None else np.zeros(6),
                                   choice.sigmas, mirrored=choice.index > 0))


def add_pose_only_factors(k: int, pose_only: list[PoseTag], T_pred: Pose3,
                          P_pred: FloatArray | None, config: EstimatorConfig,
                          graph: Any) -> None:
    """Add the deferred pose-path tags: one gated multi-tag PnP prior, or per-tag priors.

    Several accepted tags on the pose path: one multi-tag PnP on their corners (measured,
    or synthesized from the chosen branches of pose-only tags) constrains the frame far
    better than per-tag IPPE poses (a tag's rotation noise barely moves its corners).
    Gated like a tag pose; the per-tag priors are the fallback.
    """
    all_measured = all(t.observation.corners_measured for t in pose_only)
    # At initialisation nothing gates the per-tag priors: the frame's PnP (the start's)
    # enters instead, ungated.
    if (config.pose_only_frame_pnp or all_measured or P_pred is None) and len(pose_only) >= 2:
        solved = frame_pose_from_branches(
            [(t.observation, t.T_cam_tag) for t in pose_only], config)
        if solved is not None:
            frame, rms_px = solved
            # Corners that disagree (noisy detector poses) earn a looser prior.
            scale = max(1.0, rms_px / _FRAME_PNP_REFERENCE_PX)
            sigmas = np.array([FRAME_PNP_SIGMA_RAD] * 3 + [FRAME_PNP_SIGMA_M] * 3) * scale
            e = pose_innovation(T_pred, frame)
            # d^2 = e^T (P_pred + Sigma_meas)^-1 e; ungated at initialisation
            if P_pred is None or float(e @ np.linalg.solve(P_pred + np.diag(sigmas**2), e)) \
                    <= config.mahalanobis_gate:
                noise = robust_noise(gtsam.noiseModel.Diagonal.Sigmas(sigmas),
                                     config.robust_kernel, config.robust_k)
                graph.add(gtsam.PriorFactorPose3(X(k), frame, noise))
                return
    for tag in pose_only:
        graph.add(tag.factor)
