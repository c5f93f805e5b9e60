"""A bundled ar_track_alvar start is held until the gyro confirms it (slam.start_hold)."""

from __future__ import annotations

import functools
from pathlib import Path

import gtsam
import numpy as np
import pytest

import tools.replay.run as replay_run
from slam import EstimatorConfig
from slam.health import RejectReason
from slam.start_hold import rotation_offsets_rad, start_rotation
from slam.trajectory import read_tum
from tools.replay.run import DetectionSource, ReplayConfig, replay
from tools.sim.alvar import AlvarMode
from tools.sim.config import SimConfig
from tools.sim.run import run_simulation


def test_a_frame_turning_with_the_gyro_implies_the_same_start_rotation() -> None:
    R_first = gtsam.Rot3.Ypr(0.3, 0.01, -0.02).matrix()
    R_turn = gtsam.Rot3.Ypr(0.2, 0.0, 0.0).matrix()  # the gyro's turn, in base_link
    R_now = R_first @ R_turn
    offsets = rotation_offsets_rad(R_first, [start_rotation(R_now, R_turn),
                                             start_rotation(R_now, np.eye(3))])
    assert np.linalg.norm(offsets[0]) < 1e-9
    assert np.linalg.norm(offsets[1]) == pytest.approx(0.2, abs=1e-6)


@pytest.fixture(scope="module")
def jumped_start(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Development seed 3's bundle run starts inside a jump: for its first 2.2 s every tag
    # is reported from a camera 87 cm (shrinking to 29 cm) and 29 deg off the truth.
    out = tmp_path_factory.mktemp("jumped-start")
    run_simulation(SimConfig(seed=3, duration_s=8.0, alvar=True,
                             alvar_mode=AlvarMode.BUNDLE, images=False, progress=False), out)
    return out


def _fg(out: Path, monkeypatch: pytest.MonkeyPatch, **config: object) -> replay_run.EstimatorRun:
    monkeypatch.setattr(replay_run, "EstimatorConfig",
                        functools.partial(EstimatorConfig, **config))
    result = replay(ReplayConfig(bags=(out / "run.bag",), estimators=("fg",),
                                 detections=DetectionSource.PRECOMPUTED, write_mcap=False,
                                 progress=False))
    return result.runs[0]


def _errors_m(out: Path, run: replay_run.EstimatorRun) -> np.ndarray:
    truth = read_tum(out / "truth.tum")
    estimate = run.trajectory
    index = np.clip(np.searchsorted(truth.stamps_ns, estimate.stamps_ns), 0,
                    len(truth.stamps_ns) - 1)
    return np.asarray(np.linalg.norm(estimate.positions_xyz - truth.positions_xyz[index],
                                     axis=1))


def test_a_run_starting_inside_a_bundle_jump_is_not_initialised_on_it(
        jumped_start: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    run = _fg(jumped_start, monkeypatch)
    jumped = {int(line.split(",")[0]) for line in (jumped_start / "flips.csv").read_text()
              .splitlines() if line[:1].isdigit()}
    errors = _errors_m(jumped_start, run)
    assert len(errors) >= 25  # the held frames after the jump were replayed, not lost
    assert errors.max() < 0.08
    # The jumped frames were given up, each tag counted as rejected.
    given_up = [r for r in run.history if r.stamp_ns in jumped]
    assert given_up and all(dict(r.rejected).get(RejectReason.NOT_INITIALISED)
                            and r.rejected_tag_ids for r in given_up)


def test_without_the_hold_the_start_follows_the_jump(
        jumped_start: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # What start_hold_s is for: initialised on the jump, fg starts tens of cm off.
    errors = _errors_m(jumped_start, _fg(jumped_start, monkeypatch, start_hold_s=None))
    assert errors.max() > 0.3
