"""Estimators run side by side are compared fairly, and metrics.json says what it timed.

Each estimator's ROI detection is steered by its own prediction, so ekf run beside fg
must do exactly what ekf does alone; `update_ms` is the estimator's own update time.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from tools.replay.outputs import PROCESS_WIDE_KEYS
from tools.replay.run import DetectionSource, ReplayConfig, replay

ROOT = Path(__file__).resolve().parents[2]
DOCKING = ROOT / "datasets" / "pool_docking" / "run.bag"
SECONDS = 2.0


def _replay(out: Path, estimators: tuple[str, ...]) -> Path:
    replay(ReplayConfig(bags=(DOCKING,), out_dir=out, estimators=estimators,
                        detections=DetectionSource.IMAGES, max_duration_s=SECONDS,
                        write_mcap=False, progress=False))
    return out


@pytest.fixture(scope="module")
def alone(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _replay(tmp_path_factory.mktemp("alone") / "ekf", ("ekf",))


@pytest.fixture(scope="module")
def side_by_side(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _replay(tmp_path_factory.mktemp("together"), ("fg", "ekf"))


def _metrics(run: Path) -> dict:
    return json.loads((run / "metrics.json").read_text())


def test_ekf_beside_fg_sees_what_it_sees_alone(alone: Path, side_by_side: Path) -> None:
    together = side_by_side / "ekf"
    assert _metrics(together)["tag_observations"] == _metrics(alone)["tag_observations"]
    # Same detections, same updates: the estimate is the same to the last digit written.
    assert (together / "estimate.tum").read_text() == (alone / "estimate.tum").read_text()
    assert _metrics(together)["process"]["detect_passes"] == 2 * _metrics(alone)["frames"]


def test_update_ms_is_the_estimators_own_update_time(side_by_side: Path) -> None:
    for name in ("fg", "ekf"):
        run = side_by_side / name
        with (run / "health.csv").open() as stream:
            own_ms = np.array([float(row["update_ms"]) for row in csv.DictReader(stream)])
        update = _metrics(run)["update_ms"]
        # health.csv keeps 3 decimals; the pipeline's clock around the call runs longer.
        assert update["median"] == pytest.approx(float(np.median(own_ms)), abs=6e-4)
        assert update["max"] == pytest.approx(float(np.max(own_ms)), abs=6e-4)


def test_process_wide_figures_are_labelled_and_shared(side_by_side: Path) -> None:
    fg, ekf = _metrics(side_by_side / "fg"), _metrics(side_by_side / "ekf")
    for metrics in (fg, ekf):
        assert metrics["process_wide"] == list(PROCESS_WIDE_KEYS)
        assert metrics["process"]["estimators"] == ["fg", "ekf"]
        for key in ("wall_s", "realtime_factor", "peak_rss_mb"):
            assert metrics["process"][key] == metrics[key]
    assert fg["wall_s"] == ekf["wall_s"] and fg["update_ms"] != ekf["update_ms"]
