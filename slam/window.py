"""The estimator's per-frame records as a window: what a long live run keeps of its past.

A replay writes its whole causal trajectory out at `finish`, so it keeps every frame; a
live run (hours on the boat) keeps only the newest `history_frames` (the recording on
disk holds the rest). The fixed-lag smoother itself drops states older than `lag_s`,
but iSAM2 never compacts its factor list: a removed factor leaves an empty slot, ~70 a
frame. `rebuild_smoother` starts a fresh smoother from the current window's factors,
values and key times, which frees them.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import gtsam

from slam.trajectory import Trajectory
from tags.types import Pose3

__all__ = ["OnlineTrack", "rebuild_smoother"]


class OnlineTrack:
    """The causal per-frame estimates (stamp, T_map_base), the newest `maxlen` of them.

    Args:
        maxlen: frames kept; None keeps the whole run.
    """

    def __init__(self, maxlen: int | None = None) -> None:
        self.stamps_ns: deque[int] = deque(maxlen=maxlen)
        self.poses: deque[Pose3] = deque(maxlen=maxlen)

    def append(self, stamp_ns: int, T_map_base: Pose3) -> None:
        """Record one frame's estimate."""
        self.stamps_ns.append(stamp_ns)
        self.poses.append(T_map_base)

    def __len__(self) -> int:
        return len(self.stamps_ns)

    def trajectory(self) -> Trajectory:
        """Return the kept estimates as a Trajectory."""
        return Trajectory.from_poses(list(self.stamps_ns), list(self.poses))


def factor_slots(smoother: Any) -> int:
    """Return the smoother's factor slots, empty ones included (what grows)."""
    return int(smoother.getFactors().size())


def rebuild_smoother(smoother: Any, fresh: Any) -> Any:
    """Return `fresh` (an empty smoother) holding `smoother`'s window, compacted.

    The factors (marginal priors of the states already dropped included), the current
    estimate as linearization point and the key times carry over, so the next update
    solves the same problem; only iSAM2's empty slots are gone.

    Args:
        smoother: a `slam.smoother.FixedLagSmoother` in use.
        fresh: a new one with the same parameters.
    """
    factors = smoother.getFactors()
    graph = gtsam.NonlinearFactorGraph()
    for i in range(factors.size()):
        if factors.exists(i):
            graph.add(factors.at(i))
    fresh.update(graph, smoother.calculateEstimate(), smoother.timestamps())
    return fresh
