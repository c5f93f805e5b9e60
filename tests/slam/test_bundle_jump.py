"""fg against ar_track_alvar bundle jumps: every tag reported from one wrong camera."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

import tools.replay.run as replay_run
from slam import EstimatorConfig
from slam.trajectory import read_tum
from tools.replay.run import DetectionSource, ReplayConfig, replay
from tools.sim.alvar import AlvarMode
from tools.sim.config import SimConfig
from tools.sim.run import run_simulation


@pytest.fixture(scope="module")
def bundle_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Seed 11 jumps for 3 s from 7 s on, the camera error shrinking from 1 m to 13 cm.
    out = tmp_path_factory.mktemp("bundle")
    run_simulation(SimConfig(seed=11, duration_s=12.0, alvar=True,
                             alvar_mode=AlvarMode.BUNDLE, images=False, progress=False), out)
    return out


def _jump_errors_m(out: Path, monkeypatch: pytest.MonkeyPatch, **config: object) -> np.ndarray:
    monkeypatch.setattr(replay_run, "EstimatorConfig",
                        functools.partial(EstimatorConfig, **config))
    result = replay(ReplayConfig(bags=(out / "run.bag",), estimators=("fg",),
                                 detections=DetectionSource.PRECOMPUTED, write_mcap=False,
                                 progress=False))
    estimate = result.runs[0].trajectory
    truth = read_tum(out / "truth.tum")
    jumped = [int(line.split(",")[0]) for line in (out / "flips.csv").read_text().splitlines()
              if line[:1].isdigit()]
    # From the jump's onset to 1 s after its end.
    window = (estimate.stamps_ns >= min(jumped)) & (estimate.stamps_ns <= max(jumped) + 10**9)
    index = np.clip(np.searchsorted(truth.stamps_ns, estimate.stamps_ns[window]), 0,
                    len(truth.stamps_ns) - 1)
    return np.linalg.norm(estimate.positions_xyz[window] - truth.positions_xyz[index], axis=1)


def test_a_three_second_bundle_jump_moves_fg_by_less_than_nine_centimetres(
        bundle_run: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    errors = _jump_errors_m(bundle_run, monkeypatch)
    assert len(errors) >= 15
    # 6.6 cm before seen_max_sigma_m: the lone surviving tag no longer counts as seen, so
    # the zero-speed prior of a lost keyframe holds the moving boat back (8.3 cm here),
    # the price of bounding seed 15's 2 m run-away (tests/slam/test_seen.py).
    assert errors.max() < 0.09


def test_without_jump_tracking_the_shrinking_jump_passes_the_per_tag_gates(
        bundle_run: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # What bundle_jump_max_s is for: per-tag gates alone follow the jump by tens of cm.
    errors = _jump_errors_m(bundle_run, monkeypatch, bundle_jump_max_s=None)
    assert errors.max() > 0.2
