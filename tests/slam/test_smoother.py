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
