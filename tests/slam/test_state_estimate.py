"""The StateEstimate's filtered body rate: quieter than the raw gyro, and still the rate."""

from __future__ import annotations

import numpy as np

from slam import EstimatorConfig, make_estimator
from slam.synthetic import SyntheticConfig, _imu_truth, make_run


def test_filtered_body_rate_is_quieter_than_the_raw_rate_and_follows_it(
        layout, camera, rig) -> None:
    run = make_run(layout, camera, rig, SyntheticConfig(duration_s=4.0, seed=6))
    estimator = make_estimator("fg", EstimatorConfig(layout=layout, camera=camera, rig=rig))
    raw, filtered = [], []
    for stamp_ns, event in run.events():
        if isinstance(event, tuple):
            estimator.add_tags(stamp_ns, event)
            continue
        estimator.add_imu(event)
        latest = estimator.latest()
        if latest is None or stamp_ns < 1.5e9:
            continue
        assert latest.angular_velocity_filtered_base_radps is not None
        truth = _imu_truth(stamp_ns * 1e-9, rig.T_base_imu)[1]
        raw.append(latest.angular_velocity_base_radps[2] - truth[2])
        filtered.append(latest.angular_velocity_filtered_base_radps[2] - truth[2])
    raw_a, filtered_a = np.array(raw), np.array(filtered)
    assert len(raw_a) > 300
    # white gyro noise through a 0.1 s low-pass at 200 Hz: std / ~sqrt(2 x 20)
    assert np.std(filtered_a) < 0.4 * np.std(raw_a)
    # and it is still the rate: no offset beyond the raw error's
    assert abs(np.mean(filtered_a)) < abs(np.mean(raw_a)) + 0.01
