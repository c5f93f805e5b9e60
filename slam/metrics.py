"""Trajectory error metrics with evo's definitions, plus what evo lacks.

Definitions (identical to evo 1.x where they overlap; checked against evo's own code in
tests/slam/test_metrics_evo.py):

- APE translation: e_i = ||t_est,i - t_ref,i||, m, after the chosen alignment.
- APE rotation: e_i = angle(R_ref,i^T R_est,i), degrees (the angle of evo's
  `rotation_angle_deg` of E_i = P_i^-1 Q_i; the same angle either way round).
- RPE (TUM RGB-D convention, evo's `rpe_base`): for a pose pair (i, j),
  E_ij = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j) with Q the reference and P the estimate; translation
  error ||t(E_ij)||, m; rotation error angle(R(E_ij)), degrees. Pairs are chosen on the
  estimate, every `delta` frames or every `delta` metres of travelled path.
- The seven statistics (`ErrorStats`): rmse, mean, median, std (population, ddof 0),
  min, max, sse (sum of squares).

What evo lacks: interpolated association and time-offset search (`slam.association`),
yaw-only alignment (`slam.alignment`), errors over sub-trajectory lengths
(rpg_trajectory_evaluation style), the worst one-second window, and held-out scoring.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from slam.errors import TrajectoryError
from slam.trajectory import Trajectory
from tags.types import FloatArray

__all__ = [
    "DeltaUnit",
    "ErrorStats",
    "PoseErrors",
    "SegmentErrors",
    "absolute_pose_errors",
    "held_out_mask",
    "max_window_rms",
    "relative_pose_errors",
    "rotation_angle_rad",
    "rotation_matrices",
    "rpe_pairs",
    "segment_errors",
    "segment_lengths_from_fractions",
]

WINDOW_S = 1.0
"""Window of `max_error_1s_window_m`, s."""


@dataclass(frozen=True)
class ErrorStats:
    """evo's seven statistics of an error sequence (in the errors' unit).

    Attributes:
        rmse: sqrt(mean(e^2)).
        mean: mean(e).
        median: median(e).
        std: population standard deviation (ddof 0).
        min: smallest error.
        max: largest error.
        sse: sum(e^2).
    """

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float

    @classmethod
    def from_errors(cls, errors: FloatArray) -> ErrorStats:
        """Compute the statistics of a non-empty error array.

        Raises:
            TrajectoryError: if `errors` is empty.
        """
        e = np.asarray(errors, dtype=np.float64).ravel()
        if e.size == 0:
            raise TrajectoryError("no errors to summarise (nothing was matched)")
        squared = e * e
        return cls(rmse=math.sqrt(float(np.mean(squared))), mean=float(np.mean(e)),
                   median=float(np.median(e)), std=float(np.std(e)), min=float(np.min(e)),
                   max=float(np.max(e)), sse=float(np.sum(squared)))

    def as_dict(self) -> dict[str, float]:
        """Return {rmse, mean, median, std, min, max, sse} (evo's key names)."""
        return {"rmse": self.rmse, "mean": self.mean, "median": self.median, "std": self.std,
                "min": self.min, "max": self.max, "sse": self.sse}

    def scaled(self, factor: float) -> ErrorStats:
        """Return the statistics in another unit (e.g. factor 100 for m -> cm)."""
        return ErrorStats(self.rmse * factor, self.mean * factor, self.median * factor,
                          self.std * factor, self.min * factor, self.max * factor,
                          self.sse * factor * factor)


class DeltaUnit(Enum):
    """Unit of the RPE pair spacing."""

    FRAMES = "frames"
    METRES = "m"


@dataclass(frozen=True)
class PoseErrors:
    """Per-pose (APE) or per-pair (RPE) errors.

    Attributes:
        stamps_ns: (N,) stamp of each error (for RPE, the second pose of the pair), ns.
        translation_m: (N,) translation errors, m.
        rotation_deg: (N,) rotation errors, degrees.
        heading_deg: (N,) heading errors |wrap(psi_est - psi_ref)|, degrees (APE only).
    """

    stamps_ns: npt.NDArray[np.int64]
    translation_m: FloatArray
    rotation_deg: FloatArray
    heading_deg: FloatArray | None = None

    def __len__(self) -> int:
        return len(self.stamps_ns)

    @property
    def heading(self) -> ErrorStats | None:
        """Statistics of the heading errors (APE only), degrees."""
        return None if self.heading_deg is None else ErrorStats.from_errors(self.heading_deg)

    @property
    def translation(self) -> ErrorStats:
        """Statistics of the translation errors, m."""
        return ErrorStats.from_errors(self.translation_m)

    @property
    def rotation(self) -> ErrorStats:
        """Statistics of the rotation errors, degrees."""
        return ErrorStats.from_errors(self.rotation_deg)


@dataclass(frozen=True)
class SegmentErrors:
    """Relative errors over sub-trajectories of one length (rpg_trajectory_evaluation).

    Attributes:
        length_m: the sub-trajectory length along the reference path, m.
        pairs: number of sub-trajectories (one starting at every pose that has an end).
        translation_m: end-point translation error of the relative pose, m.
        rotation_deg: rotation error of the relative pose, degrees.
        translation_percent: translation error as a percentage of `length_m`.
    """

    length_m: float
    pairs: int
    translation_m: ErrorStats
    rotation_deg: ErrorStats
    translation_percent: ErrorStats

    def as_dict(self) -> dict[str, Any]:
        """Return the record as a JSON-ready dict."""
        return {"length_m": self.length_m, "pairs": self.pairs,
                "translation_m": self.translation_m.as_dict(),
                "rotation_deg": self.rotation_deg.as_dict(),
                "translation_percent": self.translation_percent.as_dict()}


def rotation_matrices(quats_xyzw: FloatArray) -> FloatArray:
    """Return the (N, 3, 3) rotation matrices of (N, 4) quaternions (qx, qy, qz, qw)."""
    # scipy normalises each quaternion first, as evo's conversion does.
    matrices: FloatArray = Rotation.from_quat(np.asarray(quats_xyzw, dtype=np.float64)
                                              .reshape(-1, 4)).as_matrix()
    return matrices


def rotation_angle_rad(R: FloatArray) -> FloatArray:
    """Return the rotation angle of each (N, 3, 3) rotation matrix, rad in [0, pi].

    Uses theta = atan2(||vee(R - R^T)|| / 2, (tr R - 1) / 2), accurate near 0 and pi
    where acos((tr R - 1) / 2) loses half the digits.
    """
    m = np.asarray(R, dtype=np.float64)
    vee = np.stack([m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0],
                    m[:, 1, 0] - m[:, 0, 1]], axis=1)
    sin_theta = 0.5 * np.linalg.norm(vee, axis=1)
    cos_theta = 0.5 * (np.trace(m, axis1=1, axis2=2) - 1.0)
    return np.arctan2(sin_theta, cos_theta)


def absolute_pose_errors(estimate: Trajectory, reference: Trajectory) -> PoseErrors:
    """Return the APE of an associated (and already aligned) pair of trajectories.

    Args:
        estimate: the estimate, pose for pose with `reference`.
        reference: the reference at the same stamps.

    Returns:
        Translation errors ||t_est - t_ref|| (m), rotation angles of R_ref^T R_est (deg),
        and heading errors (deg; the yaw part that matters for a boat).

    Raises:
        TrajectoryError: if the lengths differ or the trajectories are empty.
    """
    _check_pair(estimate, reference)
    # e_t = ||t_est - t_ref||
    translation = np.linalg.norm(estimate.positions_xyz - reference.positions_xyz, axis=1)
    R_est = rotation_matrices(estimate.orientations_quat_xyzw)
    R_ref = rotation_matrices(reference.orientations_quat_xyzw)
    # e_R = angle(R_ref^T R_est)
    R_err = np.einsum("nji,njk->nik", R_ref, R_est)
    rotation = np.degrees(rotation_angle_rad(R_err))
    # psi = atan2(R10, R00), the body x axis in the map plane; e_psi = |wrap(psi_e - psi_r)|
    heading_est = np.arctan2(R_est[:, 1, 0], R_est[:, 0, 0])
    heading_ref = np.arctan2(R_ref[:, 1, 0], R_ref[:, 0, 0])
    heading = np.degrees(np.abs(np.mod(heading_est - heading_ref + np.pi, 2 * np.pi) - np.pi))
    return PoseErrors(estimate.stamps_ns.copy(), translation, rotation, heading)


def rpe_pairs(positions_xyz: FloatArray, delta: float, unit: DeltaUnit,
              all_pairs: bool = False, rel_tol: float = 0.1) -> list[tuple[int, int]]:
    """Choose the RPE pose pairs exactly as evo does (`id_pairs_from_delta`).

    Args:
        positions_xyz: (N, 3) positions of the trajectory the pairs are chosen on, m.
        delta: spacing, in frames (an integer) or metres of travelled path.
        unit: the unit of `delta`.
        all_pairs: every pose starts a pair (else consecutive, non-overlapping pairs).
        rel_tol: with all pairs in metres, accept pairs within delta * rel_tol of delta.

    Returns:
        The (i, j) index pairs.

    Raises:
        TrajectoryError: if delta is invalid or no pair fits.
    """
    n = len(positions_xyz)
    pairs: list[tuple[int, int]]
    if delta <= 0:
        raise TrajectoryError(f"RPE delta must be positive, got {delta}")
    if unit is DeltaUnit.FRAMES:
        if not float(delta).is_integer():
            raise TrajectoryError(f"RPE delta in frames must be an integer, got {delta}")
        step = int(delta)
        if all_pairs:
            pairs = [(i, i + step) for i in range(n - step)]
        else:
            ids = list(range(0, n, step))
            pairs = list(itertools.pairwise(ids))
    else:
        steps = np.linalg.norm(np.diff(positions_xyz, axis=0), axis=1)
        if all_pairs:
            distances = np.concatenate([[0.0], np.cumsum(steps)])
            tol = delta * rel_tol
            pairs = []
            for i in range(n - 1):
                ahead = distances[i + 1:] - distances[i]
                k = int(np.argmin(np.abs(ahead - delta)))
                if abs(ahead[k] - delta) <= tol:
                    pairs.append((i, i + 1 + k))
        else:
            # Accumulate path length; start a new pair each time it reaches delta (evo).
            ids = [0]
            travelled = 0.0
            for i in range(1, n):
                travelled += float(steps[i - 1])
                if travelled >= delta:
                    ids.append(i)
                    travelled = 0.0
            pairs = list(itertools.pairwise(ids))
    if not pairs:
        raise TrajectoryError(f"RPE delta {delta} {unit.value} leaves no pose pairs among "
                              f"{n} poses; try a smaller --rpe-delta")
    return pairs


def relative_pose_errors(estimate: Trajectory, reference: Trajectory, delta: float = 1,
                         unit: DeltaUnit = DeltaUnit.FRAMES, all_pairs: bool = False,
                         pairs_from_reference: bool = False) -> PoseErrors:
    """Return the RPE of an associated pair of trajectories (evo's definition).

    Args:
        estimate: the estimate P, pose for pose with `reference`.
        reference: the reference Q at the same stamps.
        delta: pair spacing, frames or metres (see `rpe_pairs`).
        unit: unit of `delta`.
        all_pairs: use every pose as a pair start.
        pairs_from_reference: choose the pairs on the reference path (evo default: estimate).

    Returns:
        Per pair: ||t(E_ij)|| (m) and angle(R(E_ij)) (deg), stamped at pose j.

    Raises:
        TrajectoryError: if the trajectories differ in length or no pair fits.
    """
    _check_pair(estimate, reference)
    chooser = reference if pairs_from_reference else estimate
    pairs = np.array(rpe_pairs(chooser.positions_xyz, delta, unit, all_pairs), dtype=np.int64)
    return _relative_errors_for_pairs(estimate, reference, pairs)


def segment_lengths_from_fractions(reference: Trajectory,
                                   fractions: Sequence[float] = (0.1, 0.2, 0.5)) -> list[float]:
    """Return sub-trajectory lengths as fractions of the reference's path length, m."""
    steps = np.linalg.norm(np.diff(reference.positions_xyz, axis=0), axis=1)
    total = float(np.sum(steps))
    return [f * total for f in fractions if f * total > 0]


def segment_errors(estimate: Trajectory, reference: Trajectory,
                   lengths_m: Sequence[float]) -> list[SegmentErrors]:
    """Return relative errors over sub-trajectories of the given lengths.

    rpg_trajectory_evaluation's relative error: every pose i starts a sub-trajectory that
    ends at the first pose j whose reference path distance from i reaches L. The error of
    each is that of the relative pose, E_ij = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j), so it measures
    drift over L and not the absolute offset. Lengths no sub-trajectory reaches are
    skipped.

    Args:
        estimate: the estimate, pose for pose with `reference` (aligned or not: the
            relative error is invariant to a rigid alignment).
        reference: the reference at the same stamps.
        lengths_m: sub-trajectory lengths along the reference path, m.

    Returns:
        One record per length that has at least one sub-trajectory.
    """
    _check_pair(estimate, reference)
    steps = np.linalg.norm(np.diff(reference.positions_xyz, axis=0), axis=1)
    distances = np.concatenate([[0.0], np.cumsum(steps)])
    out: list[SegmentErrors] = []
    for length in lengths_m:
        if length <= 0:
            continue
        ends = np.searchsorted(distances, distances + length, side="left")
        starts = np.flatnonzero(ends < len(distances))
        if starts.size == 0:
            continue
        pairs = np.stack([starts, ends[starts]], axis=1)
        errors = _relative_errors_for_pairs(estimate, reference, pairs)
        out.append(SegmentErrors(float(length), len(pairs),
                                 ErrorStats.from_errors(errors.translation_m),
                                 ErrorStats.from_errors(errors.rotation_deg),
                                 ErrorStats.from_errors(errors.translation_m / length * 100.0)))
    return out


def max_window_rms(stamps_ns: npt.NDArray[np.int64], errors: FloatArray,
                   window_s: float = WINDOW_S) -> float:
    """Return the largest RMS error over any window of `window_s` seconds.

    A window is [t_k, t_k + W) for every sample k whose window fits in the run
    (t_k + W <= t_last); its value is sqrt(mean(e^2)) of the samples inside. This is
    `max_error_1s_window_m` for W = 1 s: the worst second, which a flip jump dominates
    while it barely moves the whole-run RMSE. A run shorter than W is one window.

    Args:
        stamps_ns: (N,) increasing stamps, ns.
        errors: (N,) errors (e.g. APE translation, m).
        window_s: window length, s.

    Returns:
        The largest windowed RMS, in the errors' unit.

    Raises:
        TrajectoryError: if there are no errors.
    """
    t = np.asarray(stamps_ns, dtype=np.int64)
    e = np.asarray(errors, dtype=np.float64)
    if e.size == 0:
        raise TrajectoryError("no errors to window")
    window_ns = round(window_s * 1e9)
    starts = np.flatnonzero(t + window_ns <= t[-1])
    if starts.size == 0:
        return math.sqrt(float(np.mean(e * e)))
    ends = np.searchsorted(t, t[starts] + window_ns, side="left")
    cumulative = np.concatenate([[0.0], np.cumsum(e * e)])
    # RMS_k = sqrt((S[end_k] - S[k]) / (end_k - k)), S the cumulative sum of e^2.
    mean_sq = (cumulative[ends] - cumulative[starts]) / (ends - starts)
    return math.sqrt(max(float(np.max(mean_sq)), 0.0))


def held_out_mask(stamps_ns: npt.NDArray[np.int64],
                  fused_intervals_ns: Sequence[tuple[int, int]]) -> npt.NDArray[np.bool_]:
    """Return True for the stamps outside every fused interval (the held-out poses).

    When the estimator fuses ground truth over some intervals (e.g. drone poses to anchor
    the tag map), only the poses outside them are a fair test.

    Args:
        stamps_ns: (N,) stamps, ns.
        fused_intervals_ns: closed intervals [start, end] during which truth was fused, ns.

    Returns:
        (N,) mask of held-out stamps.
    """
    t = np.asarray(stamps_ns, dtype=np.int64)
    keep = np.ones(t.shape, dtype=bool)
    for start, end in fused_intervals_ns:
        keep &= ~((t >= start) & (t <= end))
    return keep


def _relative_errors_for_pairs(estimate: Trajectory, reference: Trajectory,
                               pairs: npt.NDArray[np.int64]) -> PoseErrors:
    i, j = pairs[:, 0], pairs[:, 1]
    RP = rotation_matrices(estimate.orientations_quat_xyzw)
    RQ = rotation_matrices(reference.orientations_quat_xyzw)
    tP, tQ = estimate.positions_xyz, reference.positions_xyz
    # P_rel = P_i^-1 P_j = (R_i^T R_j, R_i^T (t_j - t_i)); the same for Q.
    RP_rel = np.einsum("nki,nkj->nij", RP[i], RP[j])
    RQ_rel = np.einsum("nki,nkj->nij", RQ[i], RQ[j])
    tP_rel = np.einsum("nki,nk->ni", RP[i], tP[j] - tP[i])
    tQ_rel = np.einsum("nki,nk->ni", RQ[i], tQ[j] - tQ[i])
    # E = Q_rel^-1 P_rel: R_E = RQ_rel^T RP_rel, t_E = RQ_rel^T (tP_rel - tQ_rel), and
    # ||t_E|| = ||tP_rel - tQ_rel|| since rotations keep norms.
    translation = np.linalg.norm(tP_rel - tQ_rel, axis=1)
    R_E = np.einsum("nki,nkj->nij", RQ_rel, RP_rel)
    rotation = np.degrees(rotation_angle_rad(R_E))
    return PoseErrors(estimate.stamps_ns[j].copy(), translation, rotation)


def _check_pair(estimate: Trajectory, reference: Trajectory) -> None:
    if len(estimate) != len(reference):
        raise TrajectoryError(f"trajectories must be associated first: {len(estimate)} "
                              f"estimate poses, {len(reference)} reference poses")
    if len(estimate) == 0:
        raise TrajectoryError("no poses to compare")
