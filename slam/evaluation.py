"""Score an estimate against a reference: association, alignment and every metric at once.

`evaluate` is what `berth evaluate`, replay and the report call; the metric definitions
(evo's, and what evo lacks) are in `slam.metrics`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from slam.alignment import Alignment, SimilarityTransform, align
from slam.association import (
    DEFAULT_MAX_DIFF_S,
    DEFAULT_MAX_GAP_S,
    Association,
    AssociationMethod,
    associate_by,
    estimate_time_offset,
)
from slam.errors import TrajectoryError
from slam.metrics import (
    DeltaUnit,
    PoseErrors,
    SegmentErrors,
    absolute_pose_errors,
    held_out_mask,
    max_window_rms,
    relative_pose_errors,
    segment_errors,
)
from slam.trajectory import Trajectory

__all__ = ["Evaluation", "evaluate"]


@dataclass(frozen=True)
class Evaluation:
    """Everything `evaluate` measured.

    Attributes:
        association: the matched pairs, before alignment.
        aligned_estimate: the matched estimate after alignment.
        alignment: the alignment group used.
        transform: the alignment transform applied to the estimate.
        ape: per-pose absolute errors.
        rpe: per-pair relative errors, or None if no pair fits.
        rpe_delta: RPE spacing, in `rpe_unit`.
        rpe_unit: unit of `rpe_delta`.
        max_error_1s_window_m: largest 1 s windowed RMS of the APE translation, m.
        segments: sub-trajectory errors per length.
        t_offset_estimated: True if the time offset was searched for.
        held_out: number of poses scored after removing fused intervals (None if not used).
        fused_intervals_ns: the fused intervals removed (None if not used), ns.
    """

    association: Association
    aligned_estimate: Trajectory
    alignment: Alignment
    transform: SimilarityTransform
    ape: PoseErrors
    rpe: PoseErrors | None
    rpe_delta: float
    rpe_unit: DeltaUnit
    max_error_1s_window_m: float
    segments: tuple[SegmentErrors, ...] = field(default_factory=tuple)
    t_offset_estimated: bool = False
    held_out: int | None = None
    fused_intervals_ns: tuple[tuple[int, int], ...] | None = None

    @property
    def matched_poses(self) -> int:
        """Number of estimate poses scored."""
        return len(self.ape)

    def as_dict(self) -> dict[str, Any]:
        """Return the results as one JSON-ready dict (metrics.json key names)."""
        out: dict[str, Any] = {
            "matched_poses": self.matched_poses,
            "unmatched_poses": self.association.unmatched,
            "alignment": self.alignment.value,
            "alignment_transform": self.transform.as_dict(),
            "t_offset_s": self.association.t_offset_s,
            "t_offset_estimated": self.t_offset_estimated,
            "duration_s": self.association.estimate.duration_s,
            "ape_translation_m": self.ape.translation.as_dict(),
            "ape_rotation_deg": self.ape.rotation.as_dict(),
            "heading_error_deg": None if self.ape.heading is None
            else self.ape.heading.as_dict(),
            "max_error_1s_window_m": self.max_error_1s_window_m,
            "rpe_delta": {"value": self.rpe_delta, "unit": self.rpe_unit.value},
            "rpe_translation_m": None if self.rpe is None else self.rpe.translation.as_dict(),
            "rpe_rotation_deg": None if self.rpe is None else self.rpe.rotation.as_dict(),
            "segments": [s.as_dict() for s in self.segments],
        }
        if self.held_out is not None:
            out["held_out_poses"] = self.held_out
        if self.fused_intervals_ns is not None:
            out["fused_intervals_ns"] = [[int(a), int(b)] for a, b in self.fused_intervals_ns]
        return out


def evaluate(
    estimate: Trajectory,
    reference: Trajectory,
    *,
    alignment: Alignment = Alignment.NONE,
    t_offset_s: float | None = 0.0,
    t_offset_search_s: float = 1.0,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
    rpe_delta: float = 1,
    rpe_unit: DeltaUnit = DeltaUnit.FRAMES,
    segment_lengths_m: Sequence[float] = (),
    fused_intervals_ns: Sequence[tuple[int, int]] | None = None,
    association_method: AssociationMethod = AssociationMethod.INTERPOLATE,
    max_diff_s: float = DEFAULT_MAX_DIFF_S,
) -> Evaluation:
    """Associate, align and score an estimate against a reference.

    Args:
        estimate: the trajectory to score.
        reference: the ground truth (interpolated at the estimate's stamps).
        alignment: transform fitted before the errors are taken (default none).
        t_offset_s: seconds added to the estimate stamps (t_ref = t_est + offset); None
            searches for the offset that minimises the aligned APE translation RMSE (of
            the held-out poses when `fused_intervals_ns` is given). Flip jumps weigh in
            that RMSE too: search on a run whose errors are mostly noise, not outliers.
        t_offset_search_s: half width of that search, s.
        max_gap_s: the longest reference gap interpolated across, s.
        rpe_delta: RPE pair spacing, in `rpe_unit`.
        rpe_unit: frames or metres.
        segment_lengths_m: sub-trajectory lengths for `segment_errors`, m.
        fused_intervals_ns: if given, score only the poses outside these intervals of the
            reference clock (held-out scoring), ns.
        association_method: interpolate the reference at the estimate stamps (default),
            or pair nearest stamps within `max_diff_s` as evo does.
        max_diff_s: the largest stamp difference of a nearest pair, s.

    Returns:
        The evaluation.

    Raises:
        TrajectoryError: if nothing can be matched or aligned.
    """
    estimated = t_offset_s is None
    if t_offset_s is None:
        def rmse_after_alignment(association: Association) -> float:
            est, ref = association.estimate, association.reference
            if fused_intervals_ns is not None:
                # Search on the held-out poses only, as they are the ones scored.
                keep = held_out_mask(est.stamps_ns, fused_intervals_ns)
                est, ref = est.slice(keep), ref.slice(keep)
                if len(est) < 3:
                    return math.inf
            moved, _ = align(est, ref, alignment)
            diff = moved.positions_xyz - ref.positions_xyz
            return math.sqrt(float(np.mean(np.sum(diff * diff, axis=1))))

        t_offset_s = estimate_time_offset(estimate, reference, rmse_after_alignment,
                                          search_s=t_offset_search_s, max_gap_s=max_gap_s,
                                          method=association_method, max_diff_s=max_diff_s)
    association = associate_by(association_method, estimate, reference,
                               t_offset_s=t_offset_s, max_gap_s=max_gap_s,
                               max_diff_s=max_diff_s)
    held_out: int | None = None
    if fused_intervals_ns is not None:
        keep = held_out_mask(association.estimate.stamps_ns, fused_intervals_ns)
        if not np.any(keep):
            raise TrajectoryError("every matched pose lies inside a fused interval")
        association = Association(association.estimate.slice(keep),
                                  association.reference.slice(keep),
                                  association.estimate_indices[keep], association.t_offset_s,
                                  association.unmatched)
        held_out = int(np.count_nonzero(keep))
    est, ref = association.estimate, association.reference
    moved, transform = align(est, ref, alignment)
    ape = absolute_pose_errors(moved, ref)
    try:
        rpe: PoseErrors | None = relative_pose_errors(moved, ref, rpe_delta, rpe_unit)
    except TrajectoryError:
        rpe = None
    return Evaluation(
        association=association, aligned_estimate=moved, alignment=alignment,
        transform=transform, ape=ape, rpe=rpe, rpe_delta=float(rpe_delta), rpe_unit=rpe_unit,
        max_error_1s_window_m=max_window_rms(ape.stamps_ns, ape.translation_m),
        segments=tuple(segment_errors(moved, ref, segment_lengths_m)),
        t_offset_estimated=estimated, held_out=held_out,
        fused_intervals_ns=None if fused_intervals_ns is None
        else tuple((int(a), int(b)) for a, b in fused_intervals_ns))
