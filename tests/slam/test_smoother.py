"""slam.smoother: gtsam's fixed-lag smoother's estimates, with the newest keyframe at the
root of the Bayes tree (what makes an update re-eliminate only the top)."""

from __future__ import annotations

from typing import Any

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

import slam.graph
from slam import EstimatorConfig, make_estimator
from slam.keyframes import new_smoother
from slam.smoother import FixedLagSmoother
from slam.synthetic import SyntheticConfig, make_run
from tags.types import ImuSample

_CAMERA_HZ = 15.0


def _gtsam_smoother(config: EstimatorConfig) -> Any:
    ours = new_smoother(config)
    return gtsam.IncrementalFixedLagSmoother(config.lag_s, ours.getISAM2().params())


def _feed(estimator: Any, run: Any) -> list[int]:
    # Separator marginals the newest pose's covariance needed, every 10th frame.
    depths = []
    for stamp_ns, event in run.events():
        if isinstance(event, ImuSample):
            estimator.add_imu(event)
            continue
        estimator.add_tags(stamp_ns, event)
        isam = estimator._smoother.getISAM2()
        if estimator._k > 0 and estimator._k % 10 == 0:
            before = isam.numCachedSeparatorMarginals()
            estimator._smoother.marginalCovariance(X(estimator._k))
            depths.append(isam.numCachedSeparatorMarginals() - before)
    return depths


@pytest.fixture(scope="module")
def runs(layout, camera, rig) -> dict[str, Any]:
    # 6 s at 15 Hz with corner factors (development seed): two 3 s lags.
    run = make_run(layout, camera, rig,
                   SyntheticConfig(duration_s=6.0, seed=7, camera_hz=_CAMERA_HZ))
    config = EstimatorConfig(layout=layout, camera=camera, rig=rig)
    ours = make_estimator("fg", config)
    ours_depths = _feed(ours, run)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(slam.graph, "new_smoother", _gtsam_smoother)
        reference = make_estimator("fg", config)
        reference_depths = _feed(reference, run)
    return {"config": config, "ours": ours, "reference": reference,
            "depths": (ours_depths, reference_depths)}


def test_same_estimates_as_gtsams_fixed_lag_smoother(runs) -> None:
    ours, reference = runs["ours"].finish(), runs["reference"].finish()
    assert list(ours.stamps_ns) == list(reference.stamps_ns)
    worst_m = max(float(np.linalg.norm(ours.pose(i).translation()
                                       - reference.pose(i).translation()))
                  for i in range(len(ours.stamps_ns)))
    worst_rad = max(float(np.linalg.norm(gtsam.Rot3.Logmap(
        ours.pose(i).rotation().between(reference.pose(i).rotation()))))
        for i in range(len(ours.stamps_ns)))
    assert worst_m < 1e-6 and worst_rad < 1e-6


def test_the_window_holds_only_the_lag(runs) -> None:
    config, smoother = runs["config"], runs["ours"]._smoother
    stamps = smoother.timestamps()
    poses = [t for key, t in stamps.items() if chr(gtsam.Symbol(key).chr()) == "x"]
    assert max(poses) - min(poses) <= config.lag_s + 1e-6
    assert len(poses) <= int(config.lag_s * _CAMERA_HZ) + 2
    # The marginalized states live on only as factors on the window's keys.
    assert smoother.calculateEstimate().size() == len(stamps)


def test_the_newest_pose_sits_at_the_root(runs) -> None:
    ours, reference = runs["depths"]
    # Its covariance needs at most the root's separator, not one per keyframe.
    assert max(ours) <= 2
    # gtsam's two-group ordering puts it deep (the check can tell).
    assert max(reference) > 10


def _chain(smoother: FixedLagSmoother, frames: int) -> None:
    # One new pose per update (a camera-only keyframe with no tag), 10 Hz, odometry.
    noise = gtsam.noiseModel.Isotropic.Sigma(6, 0.1)
    step = gtsam.Pose3(gtsam.Rot3(), np.array([0.1, 0.0, 0.0]))
    for i in range(frames):
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if i == 0:
            graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), noise))
        else:
            graph.add(gtsam.BetweenFactorPose3(X(i - 1), X(i), step, noise))
        values.insert(X(i), gtsam.Pose3())
        smoother.update(graph, values, {X(i): 0.1 * i})
        smoother.update()


def test_one_new_key_per_update_runs_past_the_lag() -> None:
    smoother = FixedLagSmoother(1.0, gtsam.ISAM2Params())
    _chain(smoother, 40)
    assert len(smoother.timestamps()) == 11
    assert np.allclose(smoother.calculateEstimatePose3(X(39)).translation(), [3.9, 0.0, 0.0])


class _FailsOnce:
    """An ISAM2 whose first marginalizeLeaves refuses (keys not leaves)."""

    def __init__(self, isam: Any) -> None:
        self._isam, self.refused = isam, 0

    def marginalizeLeaves(self, keys: Any) -> None:
        if not self.refused:
            self.refused += 1
            raise RuntimeError("Requesting to marginalize variables that are not leaves")
        self._isam.marginalizeLeaves(keys)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._isam, name)


def test_keys_that_are_not_leaves_are_reordered_then_marginalized() -> None:
    # Relinearizing every update (berth's setting), so the extra re-elimination does
    # not shift which later update relinearizes.
    params = gtsam.ISAM2Params()
    params.relinearizeSkip = 1
    plain, refusing = (FixedLagSmoother(1.0, params) for _ in range(2))
    refusing._isam = _FailsOnce(refusing._isam)  # type: ignore[assignment]
    _chain(plain, 30)
    _chain(refusing, 30)
    assert refusing._isam.refused == 1  # type: ignore[attr-defined]
    assert refusing.timestamps() == plain.timestamps()
    # The refused keys did leave (marginalizing them moves no estimate: only this tells).
    assert refusing.calculateEstimate().size() == len(plain.timestamps())
    for key in plain.timestamps():
        assert np.allclose(refusing.calculateEstimatePose3(key).translation(),
                           plain.calculateEstimatePose3(key).translation(), atol=1e-9)
    assert np.allclose(refusing.marginalCovariance(X(29)), plain.marginalCovariance(X(29)),
                       atol=1e-9)


class _RecordsGroups:
    """An ISAM2 that checks each update's ordering groups against the rule, from scratch."""

    def __init__(self, smoother: FixedLagSmoother) -> None:
        self._smoother, self._isam = smoother, smoother._isam
        self.checked = {"none": 0, "two": 0, "three": 0}

    def update(self, graph: Any, values: Any, removed: Any, groups: Any, *rest: Any) -> Any:
        stamps = self._smoother._stamps_s  # already holds this update's keys
        new = self._smoother.last_new
        cutoff_s = self._smoother._latest_s - self._smoother._lag_s
        leaving = {key for key, t in stamps.items() if t < cutoff_s}
        if not new or len(new) == len(stamps) or len(stamps) < 3:
            assert groups is None
            self.checked["none"] += 1
        else:
            three = bool(leaving) and len(new) >= 2
            for key in stamps:
                want = (2 if three else 1) if key in new else \
                    0 if key in leaving or not three else 1
                try:
                    got = groups.at(key)
                except (IndexError, RuntimeError):
                    got = 0  # absent keys are group 0 in Ordering::ColamdConstrained
                assert got == want, (gtsam.DefaultKeyFormatter(key), got, want)
            assert groups.size() <= len(stamps)
            self.checked["three" if three else "two"] += 1
        return self._isam.update(graph, values, removed, groups, *rest)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._isam, name)


def _checked_updates(config: EstimatorConfig, run: Any) -> dict[str, int]:
    # Feed the run with every smoother's ISAM2 behind _RecordsGroups; count the cases.
    estimator = make_estimator("fg", config)
    recorders: list[_RecordsGroups] = []
    original_update = FixedLagSmoother.update

    def update(self: FixedLagSmoother, graph: Any = None, values: Any = None,
               stamps: Any = None) -> Any:
        if not isinstance(self._isam, _RecordsGroups):
            self._isam = _RecordsGroups(self)
            recorders.append(self._isam)
        self.last_new = dict(stamps or {})  # type: ignore[attr-defined]
        return original_update(self, graph, values, stamps)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(FixedLagSmoother, "update", update)
        for stamp_ns, event in run.events():
            if isinstance(event, ImuSample):
                estimator.add_imu(event)
            else:
                estimator.add_tags(stamp_ns, event)
    return {k: sum(r.checked[k] for r in recorders) for k in ("none", "two", "three")}


def test_the_carried_ordering_groups_follow_the_rule_every_update(layout, camera,
                                                                  rig) -> None:
    # The window's group map is kept across updates (not rebuilt each one): every update's
    # map must still say what a fresh one would, through keys leaving (poses, per-frame
    # landmarks), in each case of the rule.
    run = make_run(layout, camera, rig,
                   SyntheticConfig(duration_s=2.5, seed=7, camera_hz=_CAMERA_HZ))
    for window_s in (0.3, None):  # landmarks leave before their pose, or with it
        checked = _checked_updates(EstimatorConfig(
            layout=layout, camera=camera, rig=rig, lag_s=0.8,
            corner_landmark_window_s=window_s), run)
        assert checked["three"] > 10 and checked["two"] > 0 and checked["none"] > 0, checked
