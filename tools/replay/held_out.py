"""Held-out truth scoring for a replay that fuses truth in alternating segments.

The estimator fuses truth in the even segments of `segment_s` seconds counted from its
first keyframe (`slam.factors.truth_fused_at`) and holds out the odd ones. A fused truth
prior reaches the poses around it while it stays in the fixed-lag window, so only the
middle of each held-out segment is scored: a gap of at least the smoother lag is left on
both sides of every fused segment. Smoother mode is refused outright: its written poses
are smoothed by priors from their future, fused or not.

After the run, every stamp at which truth was actually fused is checked against the
scored intervals; one inside (or within the gap of) a scored interval is an error, not a
quietly smaller score.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from slam.config import Mode
from tools.errors import ToolError

__all__ = ["check_no_truth_fused_near", "excluded_intervals_ns", "held_out_intervals_ns",
           "refuse_smoother"]


def refuse_smoother(mode: Mode, segment_s: float | None) -> None:
    """Refuse held-out scoring in smoother mode.

    Raises:
        ToolError: if truth is fused in segments while the smoother writes the poses.
    """
    if segment_s is not None and mode is Mode.SMOOTHER:
        raise ToolError("held-out truth scoring (--fuse-truth-segments) is refused in "
                        "smoother mode: truth priors fused later reach the poses it writes; "
                        "use --mode online")


def held_out_intervals_ns(start_ns: int, end_ns: int, segment_s: float,
                          gap_s: float) -> list[tuple[int, int]]:
    """Return the closed stamp intervals scored: each held-out segment less `gap_s` a side.

    Args:
        start_ns: the stamp segments are counted from (the estimator's first keyframe), ns.
        end_ns: the last stamp to score, ns.
        segment_s: length of each fused and each held-out segment, s.
        gap_s: left unscored on both sides of every fused segment (>= the smoother lag), s.

    Raises:
        ToolError: if the segments are too short to leave anything between two gaps.
    """
    if not segment_s > 2.0 * gap_s:
        raise ToolError(f"--fuse-truth-segments {segment_s:g} s leaves nothing to score: "
                        f"it must exceed twice the smoother lag ({2.0 * gap_s:g} s)")
    segment_ns, gap_ns = round(segment_s * 1e9), round(gap_s * 1e9)
    intervals = []
    k = 1
    while start_ns + k * segment_ns + gap_ns <= end_ns:
        lo = start_ns + k * segment_ns + gap_ns
        hi = min(start_ns + (k + 1) * segment_ns - gap_ns, end_ns)
        intervals.append((lo, hi))
        k += 2
    return intervals


def check_no_truth_fused_near(fused_stamps_ns: Iterable[int],
                              intervals_ns: Sequence[tuple[int, int]], gap_s: float) -> None:
    """Check that no truth was fused inside, or less than `gap_s` from, a scored interval.

    Raises:
        ToolError: naming the first offending stamp.
    """
    gap_ns = round(gap_s * 1e9)
    stamps = np.sort(np.fromiter(fused_stamps_ns, dtype=np.int64))
    for lo, hi in intervals_ns:
        near = stamps[(stamps > lo - gap_ns) & (stamps < hi + gap_ns)]
        if near.size:
            raise ToolError(f"truth was fused at {int(near[0])} ns, within {gap_s:g} s of the "
                            f"held-out interval [{lo}, {hi}] ns: its score would not be "
                            "held out")


def excluded_intervals_ns(intervals_ns: Sequence[tuple[int, int]], first_ns: int,
                          last_ns: int) -> list[tuple[int, int]]:
    """Return the closed intervals of [first_ns, last_ns] outside `intervals_ns`.

    The complement, in the form `slam.evaluation.evaluate` excludes (`fused_intervals_ns`).
    """
    out = []
    cursor = first_ns
    for lo, hi in sorted(intervals_ns):
        if lo > cursor:
            out.append((cursor, lo - 1))
        cursor = max(cursor, hi + 1)
    if cursor <= last_ns:
        out.append((cursor, last_ns))
    return out
