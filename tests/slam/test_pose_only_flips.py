"""fg on ar_track_alvar poses whose flips no formula makes (development seed 3 only)."""

from __future__ import annotations

import csv
from pathlib import Path

import gtsam
import numpy as np
import pytest

from slam.config import EstimatorConfig
from slam.frame_tags import is_bundle_frame
from tags.camera import CameraModel
from tags.layout import TagLayout
from tags.rig import RigConfig
from tags.types import TagObservation, TagPoseSolution
from tools.replay.run import DetectionSource, ReplayConfig, replay
from tools.sim.alvar import AlvarMode, FlipSource

from .alvar_runs import errors_between_m, replay_fg, simulate_alvar


@pytest.fixture(scope="module")
def pnp_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Every pose from OpenCV's iterative PnP on noisy corners; ~90 wrong reports in 12 s.
    return simulate_alvar(tmp_path_factory.mktemp("pnp_independent"), seed=3,
                          duration_s=12.0, mode=AlvarMode.INDEPENDENT, flips=FlipSource.PNP)


def _wrong_reports(flips_csv: Path) -> dict[int, set[int]]:
    wrong: dict[int, set[int]] = {}
    with flips_csv.open(newline="") as handle:
        for row in csv.DictReader(line for line in handle if not line.startswith("#")):
            wrong.setdefault(int(row["stamp_ns"]), set()).add(int(row["tag_id"]))
    return wrong


def test_fg_beats_pnp_and_ekf_on_iterative_pnp_flips_and_keeps_the_correct_tags(
        pnp_run: Path) -> None:
    result = replay(ReplayConfig(bags=(pnp_run / "run.bag",), estimators=("fg", "ekf", "pnp"),
                                 detections=DetectionSource.PRECOMPUTED, write_mcap=False,
                                 progress=False))
    runs = {run.name: run for run in result.runs}
    rmse = {name: run.metrics["ape_translation_m"]["rmse"] for name, run in runs.items()}
    # Pose priors on the reported branch (the fix undone) give 1.2 cm here, pnp 0.46.
    assert rmse["fg"] < 0.95 * min(rmse["ekf"], rmse["pnp"])
    wrong = _wrong_reports(pnp_run / "flips.csv")
    history = runs["fg"].history
    assert history is not None
    correct_rejected = sum(len(set(r.rejected_tag_ids) - wrong.get(r.stamp_ns, set()))
                           for r in history)
    assert sum(len(v) for v in wrong.values()) > 20
    assert correct_rejected <= sum(len(v) for v in wrong.values())


def _observation(tag_id: int, T_cam_tag: gtsam.Pose3) -> TagObservation:
    return TagObservation(0, tag_id, np.zeros((4, 2)), 0.15,
                          (TagPoseSolution(T_cam_tag, 0.0),), corners_measured=False)


def test_a_frame_is_a_bundle_only_if_every_tag_implies_the_same_camera(
        layout: TagLayout, camera: CameraModel, rig: RigConfig) -> None:
    estimator_config = EstimatorConfig(layout=layout, camera=camera, rig=rig)
    specs = list(estimator_config.layout)[:3]
    T_map_cam = gtsam.Pose3(gtsam.Rot3.Ypr(3.0, 0.1, -1.6), gtsam.Point3(1.5, 0.2, 0.3))
    bundle = [_observation(s.tag_id, T_map_cam.between(s.T_map_tag)) for s in specs]
    assert is_bundle_frame(bundle, estimator_config)
    # One tag's own PnP a millimetre off: per-tag reports, not a bundle.
    nudged = T_map_cam.compose(gtsam.Pose3(gtsam.Rot3(), gtsam.Point3(0.001, 0.0, 0.0)))
    independent = [*bundle[:2], _observation(specs[2].tag_id, nudged.between(specs[2].T_map_tag))]
    assert not is_bundle_frame(independent, estimator_config)
    assert not is_bundle_frame(bundle[:1], estimator_config)


@pytest.fixture(scope="module")
def pnp_start_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Development seed 6: 9 of the first frame's 10 tags are wrong iterative-PnP reports
    # (far tags), while the frame's multi-tag PnP is within 1 cm.
    return simulate_alvar(tmp_path_factory.mktemp("pnp_start"), seed=6, duration_s=3.0,
                          mode=AlvarMode.INDEPENDENT, flips=FlipSource.PNP)


def test_the_first_frame_enters_as_the_multi_tag_pnp_that_started_fg(pnp_start_run: Path) -> None:
    errors = errors_between_m(replay_fg(pnp_start_run), pnp_start_run, 0.0, 0.5)
    assert len(errors) >= 3
    # Its tags' own pose priors, ungated at the start, put the first estimate 8.1 cm off.
    assert errors.max() < 0.02
