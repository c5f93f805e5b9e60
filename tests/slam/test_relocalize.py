"""Recovery: a kidnapped boat and a long blind gap come back within 1 s of the first good
frame; the EKF baseline reports itself lost while dead reckoning (development seeds)."""

from __future__ import annotations

import numpy as np
import pytest

from slam import EstimatorConfig, make_estimator
from slam.runner import feed_run, score_against_truth
from slam.synthetic import SyntheticConfig, SyntheticRun, make_run
from tools.report.rundir import Health, read_health_csv, write_health_csv

_BACK_S = 1.0
_BAD_M = 0.05


def _recovery_s(errors, back_at_s: float) -> float:
    """Return how long after `back_at_s` the error last exceeded 5 cm, s (0 if never)."""
    t_s = errors.stamps_ns * 1e-9
    bad = np.where((t_s >= back_at_s) & (errors.translation_m > _BAD_M))[0]
    return float(t_s[bad[-1]] - back_at_s) if len(bad) else 0.0


def _kidnap_run(layout, camera, rig, offset_m: float) -> SyntheticRun:
    # Blind for 0.3 s, moved offset_m meanwhile with nothing felt by the IMU.
    return make_run(layout, camera, rig, SyntheticConfig(
        duration_s=7.0, seed=2, blind_s=((3.0, 3.3),), kidnap_at_s=3.1,
        kidnap_offset_m=(offset_m, 0.0, 0.0)))


@pytest.fixture(scope="module")
def kidnap_run(layout, camera, rig) -> SyntheticRun:
    return _kidnap_run(layout, camera, rig, 1.0)


@pytest.fixture(scope="module")
def far_kidnap_run(layout, camera, rig) -> SyntheticRun:
    return _kidnap_run(layout, camera, rig, 2.0)


def _recovery_of(layout, camera, rig, run: SyntheticRun, relocalize: bool) -> tuple[float, list]:
    config = EstimatorConfig(layout=layout, camera=camera, rig=rig) if relocalize else \
        EstimatorConfig(layout=layout, camera=camera, rig=rig, relocalize_after_s=None)
    estimator = make_estimator("fg", config)
    errors = score_against_truth(feed_run(estimator, run), run, skip_s=1.0)
    assert errors.translation_m[-1] < 0.01
    return _recovery_s(errors, 3.3), estimator.history.reinitialisation_stamps_ns()


@pytest.mark.parametrize("run_name", ["kidnap_run", "far_kidnap_run"])
def test_a_kidnapped_boat_is_relocalised_within_a_second_and_it_is_reported(
        layout, camera, rig, run_name, request) -> None:
    recovery_s, stamps = _recovery_of(layout, camera, rig, request.getfixturevalue(run_name),
                                      relocalize=True)
    assert recovery_s < _BACK_S
    assert len(stamps) == 1 and 3.3 <= stamps[0] * 1e-9 <= 3.3 + _BACK_S


def test_without_relocalization_the_kidnapped_boat_takes_longer(
        layout, camera, rig, kidnap_run, far_kidnap_run) -> None:
    # The robust kernel lets fg walk back from 1 m by itself in under a second (0.9 s),
    # but at half the speed of a re-initialisation (0.4 s); from 2 m it takes 1.5 s.
    with_s, _ = _recovery_of(layout, camera, rig, kidnap_run, relocalize=True)
    without_s, stamps = _recovery_of(layout, camera, rig, kidnap_run, relocalize=False)
    assert stamps == [] and without_s > 2.0 * with_s
    far_s, stamps = _recovery_of(layout, camera, rig, far_kidnap_run, relocalize=False)
    assert stamps == [] and far_s > _BACK_S


def test_after_a_thirty_second_blind_gap_fg_is_back_within_a_second_and_ekf_said_lost(
        layout, camera, rig) -> None:
    run = make_run(layout, camera, rig, SyntheticConfig(duration_s=35.0, seed=3,
                                                        blind_s=((3.0, 33.0),)))
    config = EstimatorConfig(layout=layout, camera=camera, rig=rig)
    fg = make_estimator("fg", config)
    errors = score_against_truth(feed_run(fg, run), run, skip_s=1.0)
    assert _recovery_s(errors, 33.0) < _BACK_S
    # latest() (what control polls between frames) must say lost once blind, too.
    ekf = make_estimator("ekf", config)
    flags = []
    for stamp_ns, event in run.events():
        if isinstance(event, tuple):
            report = ekf.add_tags(stamp_ns, event)
            latest = ekf.latest()
            if latest is not None and 5.0 < report.stamp_ns * 1e-9 < 33.0:
                flags.append((report.lost, latest.lost,
                              float(np.sqrt(np.max(np.diag(latest.covariance)[3:])))))
        else:
            ekf.add_imu(event)
    assert flags and all(report_lost and latest_lost for report_lost, latest_lost, _ in flags)
    # the covariance says so too: dead reckoning is not a centimetre estimate
    assert flags[-1][2] > 0.25


def test_clean_run_never_reinitialises(layout, camera, rig, clean_run) -> None:
    estimator = make_estimator("fg", EstimatorConfig(layout=layout, camera=camera, rig=rig))
    feed_run(estimator, clean_run)
    assert estimator.history.reinitialisation_stamps_ns() == []


def test_health_csv_keeps_the_reinitialised_column(tmp_path) -> None:
    n = 3
    health = Health(np.arange(n, dtype=float), np.ones(n, np.int64), np.zeros(n, np.int64),
                    np.zeros(n, np.int64), np.zeros(n, bool), np.ones(n),
                    np.array([False, True, False]))
    write_health_csv(tmp_path / "health.csv", health)
    back = read_health_csv(tmp_path / "health.csv")
    assert back.reinitialised is not None
    assert back.reinitialised.tolist() == [False, True, False]
