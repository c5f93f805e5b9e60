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

from .alvar_runs import errors_between_m, replay_fg, simulate_alvar


@pytest.fixture(scope="module")
def bundle_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Seed 11 jumps for 3 s from 7 s on, the camera error shrinking from 1 m to 13 cm.
    return simulate_alvar(tmp_path_factory.mktemp("bundle"), seed=11, duration_s=12.0)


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


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Development seed 21 jumps twice (3.8-6.0 s, 7.0-8.4 s). In the second, the
    # prediction admits the reference tag's mirrored branch while the tags near it
    # still pass their own gates, reported from the jumped camera.
    return simulate_alvar(tmp_path_factory.mktemp("reference"), seed=21, duration_s=10.0)


def test_a_bundle_frame_whose_reference_mirror_is_admitted_keeps_its_other_tags_out(
        reference_run: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    errors = _jump_errors_m(reference_run, monkeypatch)
    assert len(errors) >= 20
    # Keeping them dragged fg 45 cm off by the jump's end (and its velocity with it).
    assert errors.max() < 0.10


@pytest.fixture(scope="module")
def jumped_start_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Development seed 18 starts inside a jump (to 4.4 s) whose branch holds still for
    # the start hold: fg starts on the jumped camera, and the clean frames after it are
    # the mirror of its estimate about their reference tag.
    return simulate_alvar(tmp_path_factory.mktemp("jumped_start"), seed=18, duration_s=9.0)


def test_until_a_start_has_outlasted_a_jump_the_clean_frames_after_it_are_let_in(
        jumped_start_run: Path) -> None:
    errors = errors_between_m(replay_fg(jumped_start_run), jumped_start_run, 6.5, 9.0)
    assert len(errors) >= 10
    # Holding them out as the jumped camera's kept fg on the jumped start till 7.4 s.
    assert errors.max() < 0.05
