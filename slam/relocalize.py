"""When to re-initialise: consistent global solutions that the estimate disagrees with.

Once the estimate is wrong (a kidnapped boat, or 30 s of IMU dead reckoning while blind)
its gates reject the truth (tags that fail them) or its robust kernels all but ignore it
(tags just inside them), and it returns slowly or never. A frame's multi-tag PnP needs
no prediction, so when the frames' own PnP solutions lie outside the prediction's gate
and agree with each other, frame after frame, for longer than a short window, the
estimate is what is wrong and the estimator restarts from the latest PnP pose.

Pose-only (ar_track_alvar) frames need a longer window: an ar_track_alvar bundle jump is
exactly a run of consistent wrong frames (every tag reported from one mirrored camera),
and it can last up to `bundle_jump_max_s`. But a jump has an onset: the frames' own pose
leaps, from one frame to the next, by what the mirrored branch moves the camera (tens of
centimetres). When instead the run's first frame is where the last clean frame (tags
accepted, none gated) put the boat, within a second, the frames moved on smoothly and the
estimate drifted away from them (e.g. after an IMU bias corrupted by a jump, or holding
one far tag): no jump began, and the short window holds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np

from slam.config import EstimatorConfig
from slam.factors import (
    POSE_ONLY_INIT_FACTOR,
    base_pose_from_tag,
    pnp_base_pose,
    pose_innovation,
)
from slam.health import RejectReason
from slam.pose_tags import FRAME_PNP_SIGMA_M, FRAME_PNP_SIGMA_RAD, FrameTally
from tags.types import FloatArray, Pose3, TagObservation

__all__ = ["RelocalizationMonitor", "RelocalizationSettings", "disagreeing_pnp_pose",
           "frame_position_hint", "gated"]

# Rejections that mean "the estimate disagrees" (not "the tag is unusable").
_GATE_REASONS = (RejectReason.REPROJECTION, RejectReason.MAHALANOBIS,
                 RejectReason.FLIP_BRANCH, RejectReason.AMBIGUOUS, RejectReason.BUNDLE_JUMP)
# Mean normalized innovation of a frame's tags beyond which its own PnP is checked.
_SUSPICIOUS_SIGMAS = 4.0
# A clean frame older than this says nothing of where a run began (the boat moved on), s.
_CLEAN_HINT_MAX_AGE_S = 1.0


def gated(tally: FrameTally) -> bool:
    """Return True if a gate rejected one of the frame's tags (the estimate disagrees)."""
    return any(tally.rejected.get(reason, 0) for reason in _GATE_REASONS)


def disagreeing_pnp_pose(obs: list[TagObservation], T_pred: Pose3, P_pred: FloatArray,
                         tally: FrameTally, config: EstimatorConfig) -> Pose3 | None:
    """Return the frame's own multi-tag PnP T_map_base if it is outside the prediction's gate.

    The PnP (about a quarter of an update's cost) runs only for suspicious frames: some
    tag rejected by a gate, or a mean normalized innovation above 4 sigmas.

    Args:
        obs: the frame's tags.
        T_pred: predicted T_map_base.
        P_pred: its 6x6 covariance.
        tally: what the frame's tags did.
        config: PnP limits and `mahalanobis_gate`.

    Returns:
        The PnP pose, or None (the frame agrees, is not suspicious, or its PnP is poor).
    """
    if not gated(tally) and not (tally.innovations and
                           float(np.mean(tally.innovations)) > _SUSPICIOUS_SIGMAS):
        return None
    pose_only = not any(o.corners_measured for o in obs)
    solved = pnp_base_pose(obs, config)
    limit_px = config.init_max_rms_px * (POSE_ONLY_INIT_FACTOR if pose_only else 1.0)
    if solved is None or solved[1] > limit_px:
        return None
    sigmas = np.array([FRAME_PNP_SIGMA_RAD] * 3 + [FRAME_PNP_SIGMA_M] * 3) * max(1.0, solved[1])
    e = pose_innovation(T_pred, solved[0])
    # d^2 = e^T (P_pred + Sigma_pnp)^-1 e
    if float(e @ np.linalg.solve(P_pred + np.diag(sigmas**2), e)) <= config.mahalanobis_gate:
        return None
    return solved[0]


def frame_position_hint(obs: list[TagObservation], T_base_cam: Pose3,
                        config: EstimatorConfig) -> FloatArray | None:
    """Return where the frame's own tags put base_link, m: the median over its known tags.

    Cheap (one compose per tag, no PnP), for continuity between consecutive frames only;
    None if the frame has no known tag with a pose.
    """
    positions = [np.asarray(base_pose_from_tag(config.layout.tags[o.tag_id].T_map_tag,
                                               o.solutions[0].T_cam_tag,
                                               T_base_cam).translation(), dtype=float)
                 for o in obs if o.tag_id in config.layout and o.solutions]
    return np.median(np.array(positions), axis=0) if positions else None


@dataclass(frozen=True)
class RelocalizationSettings:
    """When the monitor calls for a re-initialisation.

    Attributes:
        after_s: consistent rejected frames must span at least this long, s.
        min_frames: and number at least this many.
        pose_only_after_s: the span for frames with pose-only tags only, s, unless the
            run began without a leap of the frames' own pose, or its latest frames
            (`after_s` and `min_frames` of them) have no mirror witness (then `after_s`).
        max_step_m, max_step_rad: consecutive frames' PnP poses must be this close
            (they are the same boat a frame apart), m and rad.
    """

    after_s: float = 0.4
    min_frames: int = 4
    pose_only_after_s: float = 6.0
    max_step_m: float = 0.15
    max_step_rad: float = math.radians(8.0)


class RelocalizationMonitor:
    """Tracks runs of consecutive frames whose own PnP agree but disagree with the estimate."""

    def __init__(self, settings: RelocalizationSettings) -> None:
        self._settings = settings
        self._first_ns: int | None = None
        self._frames = 0
        self._last: Pose3 | None = None
        # The run began where the last clean frame was (no jump onset).
        self._continuous = False
        # The run's latest frames without a mirror witness: first stamp, count.
        self._unwitnessed: tuple[int, int] | None = None
        self._clean_hint: tuple[int, Callable[[], FloatArray | None]] | None = None

    def reset(self) -> None:
        """Forget the current run (tags were accepted, or the estimator re-initialised)."""
        self._first_ns = None
        self._frames = 0
        self._last = None
        self._continuous = False
        self._unwitnessed = None

    def observe(self, stamp_ns: int, frame_pose: Pose3 | None, pose_only: bool,
                hint: Callable[[], FloatArray | None] | None = None,
                clean: bool = False,
                witnessed: Callable[[], bool] | None = None) -> Pose3 | None:
        """Add one frame; return the pose to re-initialise from, or None.

        Args:
            stamp_ns: frame time, ns.
            frame_pose: T_map_base from the frame's own multi-tag PnP when it is
                trustworthy and outside the prediction's gate; None otherwise (the
                frame agrees with the estimate, or says nothing).
            pose_only: the frame's tags are pose-only (no measured corners).
            hint: returns `frame_position_hint` of this frame; called only when a run
                starts after this frame, so the per-frame update pays nothing for it.
            clean: the estimate accepted the frame's tags and no gate rejected any.
            witnessed: returns `slam.tag_position.mirror_witness` of this frame (a
                pose-only run's frame could be a bundle jump of the prediction);
                called only for pose-only frames in a run. None: always witnessed.
        """
        if frame_pose is None:
            if clean and hint is not None:
                self._clean_hint = (stamp_ns, hint)
            self.reset()
            return None
        if self._last is not None and not self._close(self._last, frame_pose):
            self.reset()
        if self._first_ns is None:
            self._first_ns = stamp_ns
            self._continuous = self._continues_clean(stamp_ns, frame_pose)
        self._frames += 1
        self._last = frame_pose
        window_s, first_ns, frames = self._settings.after_s, self._first_ns, self._frames
        if pose_only and not self._continuous:
            self._count_unwitnessed(stamp_ns, witnessed)
            if self._unwitnessed is None:
                window_s = self._settings.pose_only_after_s
            else:
                # No mirror of the prediction: the short window, over those frames.
                first_ns, frames = self._unwitnessed
        if frames >= self._settings.min_frames and (stamp_ns - first_ns) * 1e-9 >= window_s:
            self.reset()
            return frame_pose
        return None

    def _count_unwitnessed(self, stamp_ns: int, witnessed: Callable[[], bool] | None) -> None:
        # The run's latest frames without a mirror witness; a witnessed frame ends them.
        if witnessed is None or witnessed():
            self._unwitnessed = None
            return
        first_ns, frames = self._unwitnessed or (stamp_ns, 0)
        self._unwitnessed = (first_ns, frames + 1)

    def _continues_clean(self, stamp_ns: int, frame_pose: Pose3) -> bool:
        # The run's first frame is where the last clean frame's tags put the boat.
        if self._clean_hint is None:
            return False
        hint_ns, hint_of = self._clean_hint
        if (stamp_ns - hint_ns) * 1e-9 > _CLEAN_HINT_MAX_AGE_S:
            return False
        hint = hint_of()
        return hint is not None and float(np.linalg.norm(
            np.asarray(frame_pose.translation()) - hint)) <= self._settings.max_step_m

    def _close(self, a: Pose3, b: Pose3) -> bool:
        step = a.between(b)
        return bool(np.linalg.norm(step.translation()) <= self._settings.max_step_m and
                    np.linalg.norm(gtsam.Rot3.Logmap(step.rotation()))
                    <= self._settings.max_step_rad)
