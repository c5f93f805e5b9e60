"""Associate an estimate with a reference trajectory by timestamp.

evo pairs poses by nearest timestamp within 10 ms, which silently drops most poses when a
30 Hz drone truth is compared with a 15 Hz estimate whose clocks are not in phase. berth
instead interpolates the reference at every estimate stamp (positions linearly, rotations
by slerp), but only inside reference gaps no longer than `max_gap_s`: interpolating across
a drop-out of the truth would invent a reference the drone never measured.

`associate_nearest` pairs poses as evo's `sync.associate_trajectories` does (nearest stamp
within a maximum difference, driven by the shorter trajectory), for statistics that equal
`evo_ape`'s on the same files; interpolation stays berth's default.

Time convention: `t_offset_s` is added to the estimate's stamps to put them on the
reference clock (evo's `offset_2` for `evo_ape ref est`), t_ref = t_est + t_offset.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from slam.errors import TrajectoryError
from slam.trajectory import Trajectory
from tags.types import FloatArray

__all__ = [
    "DEFAULT_MAX_DIFF_S",
    "DEFAULT_MAX_GAP_S",
    "Association",
    "AssociationMethod",
    "associate",
    "associate_by",
    "associate_nearest",
    "estimate_time_offset",
    "interpolate_trajectory",
    "slerp_xyzw",
]

DEFAULT_MAX_GAP_S = 0.2
"""Longest reference gap interpolated across, s (a 30 Hz truth misses 5 frames)."""

DEFAULT_MAX_DIFF_S = 0.01
"""evo's default largest stamp difference for nearest matching, s."""

BoolArray = npt.NDArray[np.bool_]


class AssociationMethod(enum.Enum):
    """How estimate poses are paired with reference poses."""

    INTERPOLATE = "interpolate"  # the reference interpolated at every estimate stamp
    NEAREST = "nearest"  # evo's nearest stamp within a maximum difference


@dataclass(frozen=True)
class Association:
    """Estimate poses paired with the reference interpolated at their stamps.

    Both trajectories carry the same stamps, on the reference clock (t_est + t_offset_s).

    Attributes:
        estimate: the matched estimate poses.
        reference: the reference interpolated at the matched stamps.
        estimate_indices: index of each matched pose in the original estimate.
        t_offset_s: offset added to the estimate stamps, s.
        unmatched: estimate poses left out (outside the reference or in a reference gap).
    """

    estimate: Trajectory
    reference: Trajectory
    estimate_indices: npt.NDArray[np.int64]
    t_offset_s: float
    unmatched: int

    @property
    def matched(self) -> int:
        """Number of matched pose pairs."""
        return len(self.estimate)


def slerp_xyzw(q0_xyzw: FloatArray, q1_xyzw: FloatArray, fraction: FloatArray) -> FloatArray:
    """Spherically interpolate unit quaternions row by row along the shorter arc.

    Args:
        q0_xyzw: (N, 4) start quaternions (qx, qy, qz, qw).
        q1_xyzw: (N, 4) end quaternions.
        fraction: (N,) interpolation parameter in [0, 1].

    Returns:
        (N, 4) unit quaternions; rows with fraction 0 or 1 are the inputs, bit for bit.
    """
    q0 = np.asarray(q0_xyzw, dtype=np.float64).reshape(-1, 4)
    q1 = np.asarray(q1_xyzw, dtype=np.float64).reshape(-1, 4)
    f = np.asarray(fraction, dtype=np.float64).reshape(-1)
    r0 = Rotation.from_quat(q0)
    # slerp(f) = R0 Exp(f Log(R0^-1 R1)); the rotation vector's angle is <= pi: short arc.
    step = (r0.inv() * Rotation.from_quat(q1)).as_rotvec()
    out = (r0 * Rotation.from_rotvec(step * f[:, None])).as_quat()
    # Keep q0's sign convention (q and -q are the same rotation).
    out = np.where(np.sum(out * q0, axis=1, keepdims=True) < 0.0, -out, out)
    out = np.where(f[:, None] == 0.0, q0, out)
    return np.where(f[:, None] == 1.0, q1, out)


def interpolate_trajectory(
    trajectory: Trajectory, stamps_ns: npt.NDArray[np.int64], max_gap_s: float = DEFAULT_MAX_GAP_S
) -> tuple[Trajectory, BoolArray]:
    """Interpolate a trajectory's poses at given stamps, refusing long gaps.

    A stamp equal to one of the trajectory's stamps takes that pose exactly. A stamp between
    two poses is interpolated (lerp + slerp) only if they are at most `max_gap_s` apart.
    Stamps before the first or after the last pose are never extrapolated.

    Args:
        trajectory: the trajectory to sample (at least one pose).
        stamps_ns: (M,) query stamps, ns, increasing.
        max_gap_s: the longest interval between two poses to interpolate across, s.

    Returns:
        The trajectory at the valid query stamps, and the (M,) mask of valid stamps.
    """
    query = np.asarray(stamps_ns, dtype=np.int64)
    stamps = trajectory.stamps_ns
    n = len(stamps)
    if n == 0 or len(query) == 0:
        empty = np.zeros(len(query), dtype=bool)
        return trajectory.slice(np.zeros(n, dtype=bool)), empty
    # upper: the first pose at or after the query stamp.
    upper = np.searchsorted(stamps, query, side="left")
    inside = (query >= stamps[0]) & (query <= stamps[-1])
    upper_c = np.clip(upper, 0, n - 1)
    exact = inside & (stamps[upper_c] == query)
    lower_c = np.clip(upper_c - 1, 0, n - 1)
    gap_ns = stamps[upper_c] - stamps[lower_c]
    max_gap_ns = round(max_gap_s * 1e9)
    valid = exact | (inside & (gap_ns <= max_gap_ns))
    idx_hi = upper_c[valid]
    idx_lo = np.where(exact[valid], idx_hi, lower_c[valid])
    t_q = query[valid]
    span = (stamps[idx_hi] - stamps[idx_lo]).astype(np.float64)
    # Integer differences first: float seconds since 1970 lose ns resolution.
    fraction = np.where(span > 0, (t_q - stamps[idx_lo]).astype(np.float64)
                        / np.where(span > 0, span, 1.0), 0.0)
    p0, p1 = trajectory.positions_xyz[idx_lo], trajectory.positions_xyz[idx_hi]
    # p(t) = p0 + f (p1 - p0)
    positions = p0 + fraction[:, None] * (p1 - p0)
    positions = np.where(fraction[:, None] == 0.0, p0, positions)
    quats = slerp_xyzw(trajectory.orientations_quat_xyzw[idx_lo],
                       trajectory.orientations_quat_xyzw[idx_hi], fraction)
    return Trajectory(t_q.astype(np.int64), positions, quats), valid


def associate(
    estimate: Trajectory,
    reference: Trajectory,
    *,
    t_offset_s: float = 0.0,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
) -> Association:
    """Pair every estimate pose with the reference interpolated at its stamp.

    Args:
        estimate: the trajectory to score.
        reference: the ground truth.
        t_offset_s: added to the estimate stamps to put them on the reference clock, s.
        max_gap_s: the longest reference gap to interpolate across, s.

    Returns:
        The association (both trajectories on the reference clock).

    Raises:
        TrajectoryError: if no estimate pose falls inside the reference.
    """
    offset_ns = round(t_offset_s * 1e9)
    stamps_ref_clock = estimate.stamps_ns + np.int64(offset_ns)
    ref_at, valid = interpolate_trajectory(reference, stamps_ref_clock, max_gap_s)
    if not np.any(valid):
        raise TrajectoryError(
            f"no estimate pose lies within the reference (estimate {_span(estimate)}, "
            f"reference {_span(reference)}, offset {t_offset_s:+.3f} s, max gap {max_gap_s} s)")
    est = Trajectory(stamps_ref_clock[valid], estimate.positions_xyz[valid],
                     estimate.orientations_quat_xyzw[valid])
    return Association(est, ref_at, np.flatnonzero(valid).astype(np.int64), t_offset_s,
                       int(len(valid) - np.count_nonzero(valid)))


def _nearest_indices(short_ns: npt.NDArray[np.int64], long_ns: npt.NDArray[np.int64],
                     max_diff_ns: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    # evo's matching_time_indices, vectorised: for each short stamp the nearest long stamp
    # (the upper one only when strictly nearer), kept when within max_diff.
    n = len(long_ns)
    upper = np.clip(np.searchsorted(long_ns, short_ns, side="right"), 0, n - 1)
    diff_ub = (long_ns[upper] - short_ns).astype(np.float64)
    diff_lb = np.where(upper > 0, (short_ns - long_ns[np.maximum(upper - 1, 0)]), np.inf)
    take_ub = (diff_ub <= max_diff_ns) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff_ns) & (diff_lb <= diff_ub)
    inside = ((short_ns >= long_ns[0] - max_diff_ns) & (short_ns <= long_ns[-1] + max_diff_ns))
    keep = inside & (take_ub | take_lb)
    best = np.where(take_ub, upper, upper - 1)
    return np.flatnonzero(keep).astype(np.int64), best[keep].astype(np.int64)


def associate_nearest(
    estimate: Trajectory,
    reference: Trajectory,
    *,
    t_offset_s: float = 0.0,
    max_diff_s: float = DEFAULT_MAX_DIFF_S,
) -> Association:
    """Pair poses by nearest stamp within `max_diff_s`, exactly as evo does.

    As evo's `sync.associate_trajectories(reference, estimate, max_diff, offset_2)`: the
    trajectory with fewer poses (the estimate on a tie) is walked, each of its poses paired
    with the other's nearest pose when at most `max_diff_s` away (stamps compared in ns
    here, in float seconds in evo). The matched reference poses are not interpolated; they
    carry the estimate's stamps (on the reference clock) so that both trajectories of the
    association share stamps.

    Args:
        estimate: the trajectory to score.
        reference: the ground truth.
        t_offset_s: added to the estimate stamps to put them on the reference clock, s.
        max_diff_s: the largest stamp difference of a pair, s.

    Returns:
        The association.

    Raises:
        TrajectoryError: if no pair matches, or one estimate pose would be paired twice.
    """
    est_ns = estimate.stamps_ns + np.int64(round(t_offset_s * 1e9))
    ref_ns = reference.stamps_ns
    max_diff_ns = round(max_diff_s * 1e9)
    if len(est_ns) == 0 or len(ref_ns) == 0:
        raise TrajectoryError("nothing to associate: a trajectory is empty")
    if len(ref_ns) > len(est_ns):
        est_idx, ref_idx = _nearest_indices(est_ns, ref_ns, max_diff_ns)
    else:
        ref_idx, est_idx = _nearest_indices(ref_ns, est_ns, max_diff_ns)
    if len(est_idx) == 0:
        raise TrajectoryError(
            f"no estimate pose lies within {max_diff_s} s of a reference pose (estimate "
            f"{_span(estimate)}, reference {_span(reference)}, offset {t_offset_s:+.3f} s)")
    if np.any(np.diff(est_idx) <= 0):
        raise TrajectoryError(
            "nearest matching pairs one estimate pose with two reference poses; use a "
            "smaller --t-max-diff or interpolated association")
    stamps = est_ns[est_idx]
    est = Trajectory(stamps, estimate.positions_xyz[est_idx],
                     estimate.orientations_quat_xyzw[est_idx])
    ref = Trajectory(stamps.copy(), reference.positions_xyz[ref_idx],
                     reference.orientations_quat_xyzw[ref_idx])
    return Association(est, ref, est_idx, t_offset_s, int(len(est_ns) - len(est_idx)))


def associate_by(
    method: AssociationMethod,
    estimate: Trajectory,
    reference: Trajectory,
    *,
    t_offset_s: float = 0.0,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
    max_diff_s: float = DEFAULT_MAX_DIFF_S,
) -> Association:
    """Associate with `associate` (interpolation) or `associate_nearest` (evo's).

    Raises:
        TrajectoryError: if nothing matches.
    """
    if method is AssociationMethod.NEAREST:
        return associate_nearest(estimate, reference, t_offset_s=t_offset_s,
                                 max_diff_s=max_diff_s)
    return associate(estimate, reference, t_offset_s=t_offset_s, max_gap_s=max_gap_s)


def estimate_time_offset(
    estimate: Trajectory,
    reference: Trajectory,
    cost: Callable[[Association], float],
    *,
    search_s: float = 1.0,
    step_s: float = 0.01,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
    min_match_fraction: float = 0.5,
    method: AssociationMethod = AssociationMethod.INTERPOLATE,
    max_diff_s: float = DEFAULT_MAX_DIFF_S,
) -> float:
    """Find the time offset that minimises a cost of the association (e.g. RMS APE).

    A grid over [-search_s, search_s] in `step_s` steps finds the basin; a bounded Brent
    search refines within one step of the best grid point. Offsets that match fewer than
    `min_match_fraction` of the estimate poses are rejected, so that the search cannot win
    by sliding the estimate off the reference.

    Args:
        estimate: the trajectory to score.
        reference: the ground truth.
        cost: a function of an association to minimise (e.g. translation RMSE after
            alignment), m or any unit.
        search_s: half width of the search window, s.
        step_s: grid step, s.
        max_gap_s: the longest reference gap to interpolate across, s.
        min_match_fraction: the smallest acceptable fraction of matched poses.
        method: the association to score each offset with.
        max_diff_s: the largest stamp difference of a pair with nearest matching, s.

    Returns:
        The offset t_ref - t_est, s.

    Raises:
        TrajectoryError: if no offset in the window matches enough poses.
    """
    need = max(3, math.ceil(min_match_fraction * len(estimate)))

    def objective(offset_s: float) -> float:
        try:
            association = associate_by(method, estimate, reference, t_offset_s=offset_s,
                                       max_gap_s=max_gap_s, max_diff_s=max_diff_s)
        except TrajectoryError:
            return math.inf
        if association.matched < need:
            return math.inf
        try:
            return float(cost(association))
        except TrajectoryError:
            return math.inf

    grid = np.arange(-search_s, search_s + 0.5 * step_s, step_s)
    values = np.array([objective(float(t)) for t in grid])
    if not np.any(np.isfinite(values)):
        raise TrajectoryError(
            f"no time offset within +-{search_s} s matches {need} of {len(estimate)} poses")
    best = int(np.argmin(values))
    lo = float(grid[max(best - 1, 0)])
    hi = float(grid[min(best + 1, len(grid) - 1)])
    if hi <= lo:
        return float(grid[best])
    result = minimize_scalar(objective, bounds=(lo, hi), method="bounded",
                             options={"xatol": 1e-6})
    refined = float(result.x)
    return refined if objective(refined) <= values[best] else float(grid[best])


def _span(trajectory: Trajectory) -> str:
    if len(trajectory) == 0:
        return "empty"
    t = trajectory.stamps_s
    return f"{t[0]:.3f}..{t[-1]:.3f} s"
