"""A fixed-lag iSAM2 smoother whose newest states are eliminated last.

gtsam's IncrementalFixedLagSmoother orders every update with two groups only (the keys to
marginalize first, all others after), so iSAM2 drops its own "new keys last" rule: the
window's chain came out eliminated newest-first, its root at the oldest keyframe. Every
update then re-eliminated the whole chain (the new factors touch its bottom), and the
newest pose's marginal covariance needed a separator marginal per keyframe (~40).
Here the new keys go last, so the newest keyframe is the root, an update re-eliminates
the top of the tree and the leaving keys are leaves at its bottom: ~35 % less CPU per fg
frame at the same estimates (dev seed 7, to 1e-6 m). The interface is the subset of
IncrementalFixedLagSmoother's that berth uses.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gtsam

__all__ = ["FixedLagSmoother"]

# Ordering groups: eliminated first (leaving), the rest of the window, this update's keys.
_LEAVING, _WINDOW, _NEW = 0, 1, 2


class FixedLagSmoother:
    """iSAM2 over the keys of the last `lag_s` seconds, marginalizing older ones.

    Args:
        lag_s: keys stamped earlier than (latest stamp - lag_s) are marginalized.
        params: gtsam.ISAM2Params.
    """

    def __init__(self, lag_s: float, params: Any) -> None:
        self._isam: Any = gtsam.ISAM2(params)
        self._lag_s = lag_s
        self._stamps_s: dict[int, float] = {}
        self._latest_s = float("-inf")
        self._result: Any = None
        # Every key of the window at _WINDOW, kept across updates: building the ~300-key
        # map afresh cost a tenth of an fg frame. None until built (and after a failure).
        self._window_groups: Any = None

    def update(self, graph: Any = None, values: Any = None,
               stamps: Mapping[int, float] | None = None) -> Any:
        """Add factors, values and key times (s); solve; marginalize keys out of the lag.

        Returns:
            The iSAM2 update's gtsam.ISAM2Result.

        Raises:
            RuntimeError: gtsam's, if the system is indeterminate.
        """
        graph = gtsam.NonlinearFactorGraph() if graph is None else graph
        values = gtsam.Values() if values is None else values
        new = dict(stamps or {})
        self._stamps_s.update(new)
        if new:
            self._latest_s = max(self._latest_s, max(new.values()))
        cutoff_s = self._latest_s - self._lag_s
        leaving = [key for key, stamp_s in self._stamps_s.items() if stamp_s < cutoff_s]
        window_groups, self._window_groups = self._window_groups, None
        groups = self._ordering_groups(leaving, new, window_groups)
        self._result = self._isam.update(graph, values, [], groups)
        if leaving:
            self._marginalize(leaving)
        self._window_groups = self._carry_groups(window_groups, leaving, new)
        return self._result

    def _ordering_groups(self, leaving: list[int], new: Mapping[int, float],
                         window_groups: Any) -> Any:
        # CCOLAMD wants every group below the number of variables it orders, and iSAM2
        # passes it only the affected ones: the new keys and at least the one old key
        # they hang on. So three groups only when two or more keys are new, two for one,
        # and iSAM2's own ordering while nothing is new, everything is, or the window
        # is tiny. A key the map leaves out is in group 0 (gtsam's
        # Ordering::ColamdConstrained), so _LEAVING keys need no entry.
        if not new or len(new) == len(self._stamps_s) or len(self._stamps_s) < 3:
            return None
        if not (leaving and len(new) >= 2):
            groups: Any = gtsam.KeyGroupMap()
            for key in new:
                groups.insert2(key, _WINDOW)
            return groups
        if window_groups is None:  # the window's keys before this update, at _WINDOW
            window_groups = self._old_keys_map(new)
        for key in leaving:
            window_groups.erase(key)
        for key in new:
            window_groups.erase(key)
            window_groups.insert2(key, _NEW)
        return window_groups

    def _carry_groups(self, window_groups: Any, leaving: list[int],
                      new: Mapping[int, float]) -> Any:
        # After an update: this update's keys join the rest of the window at _WINDOW and
        # the marginalized ones are gone, so the next update changes only those entries.
        groups: Any = self._old_keys_map(new) if window_groups is None else window_groups
        for key in leaving:
            groups.erase(key)
        for key in new:
            groups.erase(key)
            if key in self._stamps_s:
                groups.insert2(key, _WINDOW)
        return groups if groups.size() == len(self._stamps_s) else None

    def _old_keys_map(self, new: Mapping[int, float]) -> Any:
        # The map afresh: every key of the window but this update's, at _WINDOW.
        groups: Any = gtsam.KeyGroupMap()
        for key in self._stamps_s:
            if key not in new:
                groups.insert2(key, _WINDOW)
        return groups

    def _marginalize(self, leaving: list[int]) -> None:
        try:
            self._isam.marginalizeLeaves(_key_list(leaving))
        except RuntimeError:
            # Not all leaves (an ordering from before they were the oldest): re-eliminate
            # the whole window with the leaving keys first, then they are.
            first = set(leaving)
            groups: Any = gtsam.KeyGroupMap()
            for key in self._stamps_s:
                groups.insert2(key, _LEAVING if key in first else _WINDOW)
            self._isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [], groups,
                              None, _key_list(list(self._stamps_s)))
            self._isam.marginalizeLeaves(_key_list(leaving))
        for key in leaving:
            del self._stamps_s[key]

    def timestamps(self) -> dict[int, float]:
        """Return the key times of the window, s."""
        return dict(self._stamps_s)

    def calculateEstimate(self) -> Any:
        """Return the current estimate of every key (gtsam.Values)."""
        return self._isam.calculateEstimate()

    def calculateEstimatePose3(self, key: int) -> Any:
        """Return a pose key's estimate."""
        return self._isam.calculateEstimatePose3(key)

    def calculateEstimateVector(self, key: int) -> Any:
        """Return a vector key's estimate."""
        return self._isam.calculateEstimateVector(key)

    def calculateEstimateConstantBias(self, key: int) -> Any:
        """Return an IMU bias key's estimate."""
        return self._isam.calculateEstimateConstantBias(key)

    def calculateEstimateDouble(self, key: int) -> float:
        """Return a scalar key's estimate."""
        return float(self._isam.calculateEstimateDouble(key))

    def marginalCovariance(self, key: int) -> Any:
        """Return a key's marginal covariance (its tangent space)."""
        return self._isam.marginalCovariance(key)

    def getFactors(self) -> Any:
        """Return the smoother's factor graph (empty slots included)."""
        return self._isam.getFactorsUnsafe()

    def getISAM2(self) -> Any:
        """Return the underlying gtsam.ISAM2."""
        return self._isam

    def getISAM2Result(self) -> Any:
        """Return the last update's gtsam.ISAM2Result."""
        return self._result


class GtsamFixedLagSmoother:
    """gtsam's IncrementalFixedLagSmoother behind `FixedLagSmoother`'s interface.

    Used while the surface height is a graph variable (`water_plane_sigma_m`): with that
    key refreshed every keyframe, `FixedLagSmoother` loses the newest pose from iSAM2's
    delta ("x21 is not in this VectorValues", found by `berth bench fg_robust` on this
    stop's merge; not yet understood), so that variant keeps gtsam's own smoother.
    """

    def __init__(self, lag_s: float, params: Any) -> None:
        self._smoother = gtsam.IncrementalFixedLagSmoother(lag_s, params)

    def update(self, graph: Any = None, values: Any = None,
               stamps: Mapping[int, float] | None = None) -> Any:
        """Add factors, values and key times (s); solve; marginalize keys out of the lag."""
        key_stamps: Any = gtsam.FixedLagSmootherKeyTimestampMap()
        for key, stamp in (stamps or {}).items():
            key_stamps.insert((key, stamp))
        return self._smoother.update(
            gtsam.NonlinearFactorGraph() if graph is None else graph,
            gtsam.Values() if values is None else values, key_stamps)

    def timestamps(self) -> dict[int, float]:
        """Return the key times of the window, s."""
        return {int(k): float(v) for k, v in self._smoother.timestamps().items()}

    def calculateEstimate(self) -> Any:
        """Return the current estimate of every key (gtsam.Values)."""
        return self._smoother.calculateEstimate()

    def calculateEstimatePose3(self, key: int) -> Any:
        """Return a pose key's estimate."""
        return self._smoother.calculateEstimatePose3(key)

    def calculateEstimateVector(self, key: int) -> Any:
        """Return a vector key's estimate."""
        return self._smoother.calculateEstimateVector(key)

    def calculateEstimateConstantBias(self, key: int) -> Any:
        """Return an IMU bias key's estimate."""
        return self._smoother.calculateEstimateConstantBias(key)

    def calculateEstimateDouble(self, key: int) -> float:
        """Return a scalar key's estimate."""
        return float(self._smoother.calculateEstimate().atDouble(key))

    def marginalCovariance(self, key: int) -> Any:
        """Return a key's marginal covariance (its tangent space)."""
        return self._smoother.marginalCovariance(key)

    def getFactors(self) -> Any:
        """Return the smoother's factor graph (empty slots included)."""
        return self._smoother.getFactors()

    def getISAM2(self) -> Any:
        """Return the underlying gtsam.ISAM2."""
        return self._smoother.getISAM2()

    def getISAM2Result(self) -> Any:
        """Return the last update's gtsam.ISAM2Result."""
        return self._smoother.getISAM2Result()


def _key_list(keys: list[int]) -> Any:
    out = gtsam.KeyList()
    for key in keys:
        out.push_back(key)
    return out
