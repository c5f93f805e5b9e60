"""berth replay and berth demo on the embedded docking run and on bad input."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from slam.evaluation import evaluate
from slam.trajectory import read_tum
from tools.bags import BagSource, TopicKind
from tools.cli.main import main as berth
from tools.replay.run import DetectionSource, ReplayConfig, replay

ROOT = Path(__file__).resolve().parents[2]
DOCKING = ROOT / "datasets" / "pool_docking" / "run.bag"
REALDATA = ROOT / ".." / "shared" / "realdata"

STABLE_KEYS = (
    "estimator", "mode", "frames", "imu_samples", "tag_observations",
    "observations_rejected", "duration_s", "wall_s", "realtime_factor", "update_ms",
    "matched_poses", "ape_translation_m", "ape_rotation_deg", "max_error_1s_window_m",
)
SEVEN = ("rmse", "mean", "median", "std", "min", "max", "sse")


@pytest.fixture(scope="module")
def image_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("replay") / "fg"
    replay(ReplayConfig(bags=(DOCKING,), out_dir=out, estimators=("fg",),
                        detections=DetectionSource.IMAGES, max_duration_s=8.0, progress=False))
    return out


def test_replay_writes_the_stable_outputs_with_every_documented_key(image_run: Path) -> None:
    metrics = json.loads((image_run / "metrics.json").read_text())
    for key in STABLE_KEYS:
        assert key in metrics, key
    for key in SEVEN:
        assert key in metrics["ape_translation_m"] and key in metrics["ape_rotation_deg"]
    assert set(metrics["update_ms"]) == {"median", "p99", "max"}
    assert metrics["estimator"] == "fg" and metrics["mode"] == "online"
    # 8 s of a 15 Hz camera and a 200 Hz IMU.
    assert 115 <= metrics["frames"] <= 122
    assert 1550 <= metrics["imu_samples"] <= 1610
    assert metrics["matched_poses"] >= 110


def test_detection_and_fg_track_the_embedded_run_within_two_centimetres(image_run: Path) -> None:
    metrics = json.loads((image_run / "metrics.json").read_text())
    assert metrics["ape_translation_m"]["rmse"] < 0.02
    assert metrics["ape_translation_m"]["max"] < 0.08
    assert metrics["heading_error_deg"]["rmse"] < 1.0


def test_replay_metrics_agree_with_scoring_its_own_files(image_run: Path) -> None:
    metrics = json.loads((image_run / "metrics.json").read_text())
    again = evaluate(read_tum(image_run / "estimate.tum"), read_tum(image_run / "truth.tum"))
    assert again.matched_poses == metrics["matched_poses"]
    assert again.ape.translation.rmse == pytest.approx(metrics["ape_translation_m"]["rmse"],
                                                       abs=1e-9)


def test_health_has_one_row_per_frame_and_the_mcap_opens_as_a_bag(image_run: Path) -> None:
    metrics = json.loads((image_run / "metrics.json").read_text())
    with (image_run / "health.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == metrics["frames"]
    assert {"t_s", "accepted", "rejected", "rejected_flip", "lost", "update_ms"} <= set(rows[0])
    source = BagSource(image_run / "estimate.mcap",
                       kinds={TopicKind.ESTIMATE, TopicKind.PATH, TopicKind.TAGS},
                       topics={TopicKind.ESTIMATE: "/berth/odom"})
    estimates = list(source.records(only=(TopicKind.ESTIMATE,)))
    assert len(estimates) >= 0.9 * metrics["frames"]
    assert source.topic(TopicKind.PATH) is not None and source.topic(TopicKind.TAGS) is not None


def test_flipped_alvar_poses_do_not_move_fg_but_move_ekf_and_pnp(tmp_path: Path) -> None:
    result = replay(ReplayConfig(bags=(DOCKING,), out_dir=tmp_path, estimators=("fg", "ekf", "pnp"),
                                 detections=DetectionSource.PRECOMPUTED, write_mcap=False,
                                 progress=False))
    by_name = {run.name: run.metrics for run in result.runs}
    # fg keeps what a flip does not change (the corners), so it drops fewer tags than
    # there are flips (it used to reject them, and correct tags with them).
    flips = sum(line[:1].isdigit() for line in
                (DOCKING.parent / "flips.csv").read_text().splitlines())
    assert by_name["fg"]["observations_rejected"] <= flips
    fg_max = by_name["fg"]["ape_translation_m"]["max"]
    assert fg_max < 0.05
    assert fg_max < 0.6 * by_name["pnp"]["ape_translation_m"]["max"]
    assert fg_max < 0.6 * by_name["ekf"]["ape_translation_m"]["max"]
    assert (tmp_path / "fg" / "estimate.tum").exists()
    assert (tmp_path / "pnp" / "metrics.json").exists()


def test_a_corrupt_bag_is_one_line_naming_the_file_and_exit_code_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "broken.bag"
    bad.write_bytes(DOCKING.read_bytes()[:4096])
    assert berth(["replay", str(bad), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("berth: error:") and "broken.bag" in err and "\n" not in err
    assert not (tmp_path / "out" / "estimate.tum").exists()


def test_asking_for_tags_in_a_bag_without_camera_or_detections_says_so(
        capsys: pytest.CaptureFixture[str]) -> None:
    imu_only = REALDATA / "robot_localization" / "test2.bag"
    if not imu_only.exists():
        pytest.skip("shared realdata not present")
    assert berth(["replay", str(imu_only), "--fuse", "tags,imu"]) == 1
    err = capsys.readouterr().err
    assert "--fuse tags: not in the recording" in err and "test2.bag" in err
    assert err.count("\n") == 1


def test_unknown_estimator_is_a_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert berth(["replay", str(DOCKING), "--estimator", "fg,kalman"]) == 1
    assert "unknown estimator kalman" in capsys.readouterr().err


def test_berth_demo_prints_the_table_and_writes_the_report(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "tools.cli.main", "demo", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=600, check=False, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert "fg (images)" in done.stdout and "pnp (alvar)" in done.stdout
    html = (tmp_path / "report.html").read_text()
    assert "<img" in html and "fg (online, images)" in html
    fg = json.loads((tmp_path / "images" / "fg" / "metrics.json").read_text())
    assert fg["ape_translation_m"]["rmse"] <= 0.02
