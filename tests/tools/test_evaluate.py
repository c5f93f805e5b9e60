"""`berth evaluate`: TUM and bag inputs, the table, --json keys, errors as one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from slam.alignment import SimilarityTransform
from slam.association import interpolate_trajectory
from slam.trajectory import Trajectory, write_tum
from tags.types import StateEstimate
from tests.slam.metrics_fixtures import boat_truth, noisy_copy, rot_z
from tools.cli.main import main as berth

STATS = {"rmse", "mean", "median", "std", "min", "max", "sse"}


@pytest.fixture()
def pair(tmp_path: Path) -> tuple[Path, Path, Trajectory, Trajectory]:
    truth = boat_truth(duration_s=12.0, rate_hz=30.0)
    sampled, _ = interpolate_trajectory(truth, truth.stamps_ns[3:-3:2] + 7_000_000)
    estimate = noisy_copy(sampled, np.random.default_rng(4), sigma_m=0.01)
    write_tum(tmp_path / "truth.tum", truth)
    write_tum(tmp_path / "estimate.tum", estimate)
    return tmp_path / "estimate.tum", tmp_path / "truth.tum", estimate, truth


def _json_run(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:  # type: ignore[type-arg]
    assert berth(["evaluate", *argv, "--json"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    result = json.loads(out)
    assert isinstance(result, dict)
    return result


def test_evaluate_json_is_one_object_with_the_stable_keys(
        pair: tuple[Path, Path, Trajectory, Trajectory],
        capsys: pytest.CaptureFixture[str]) -> None:
    est, truth, estimate, _ = pair
    result = _json_run(capsys, str(est), "--truth", str(truth))
    for key in ("matched_poses", "unmatched_poses", "alignment", "t_offset_s",
                "ape_translation_m", "ape_rotation_deg", "rpe_translation_m",
                "rpe_rotation_deg", "max_error_1s_window_m", "segments", "estimate", "truth"):
        assert key in result
    for key in ("ape_translation_m", "ape_rotation_deg", "rpe_translation_m",
                "rpe_rotation_deg"):
        assert set(result[key]) == STATS
    # A 15 Hz estimate 7 ms out of phase with 30 Hz truth: every pose is matched.
    assert result["matched_poses"] == len(estimate)
    assert result["alignment"] == "none"
    assert 0.005 < result["ape_translation_m"]["rmse"] < 0.03
    assert [round(s["length_m"] / result["segments"][-1]["length_m"], 3)
            for s in result["segments"]] == [0.2, 0.4, 1.0]


def test_evaluate_prints_a_table_of_the_seven_statistics(
        pair: tuple[Path, Path, Trajectory, Trajectory],
        capsys: pytest.CaptureFixture[str]) -> None:
    est, truth, _, _ = pair
    assert berth(["evaluate", str(est), "--truth", str(truth), "--rpe-delta", "0.3m"]) == 0
    out = capsys.readouterr().out
    header = next(line for line in out.splitlines() if "rmse" in line)
    assert header.split() == ["rmse", "mean", "median", "std", "min", "max", "sse"]
    assert "APE translation (m)" in out and "APE rotation (deg)" in out
    assert "RPE translation (m) / 0.3 m" in out
    assert "max_error_1s_window_m" in out


def test_evaluate_yaw_alignment_removes_a_rotated_map(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = boat_truth(duration_s=10.0)
    rotated = SimilarityTransform(rot_z(0.5), np.array([0.3, -0.2, 0.0])).apply(truth)
    write_tum(tmp_path / "truth.tum", truth)
    write_tum(tmp_path / "rotated.tum", rotated)
    none = _json_run(capsys, str(tmp_path / "rotated.tum"), "--truth",
                     str(tmp_path / "truth.tum"))
    se2 = _json_run(capsys, str(tmp_path / "rotated.tum"), "--truth",
                    str(tmp_path / "truth.tum"), "--align", "se2")
    assert none["ape_translation_m"]["rmse"] > 0.3
    assert se2["ape_translation_m"]["rmse"] < 1e-6
    assert se2["alignment_transform"]["yaw_deg"] == pytest.approx(-np.degrees(0.5), abs=1e-6)


def test_evaluate_auto_time_offset_recovers_a_shifted_clock(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = boat_truth(duration_s=20.0)
    late = Trajectory(truth.stamps_ns[::2] - 250_000_000, truth.positions_xyz[::2],
                      truth.orientations_quat_xyzw[::2])
    write_tum(tmp_path / "truth.tum", truth)
    write_tum(tmp_path / "late.tum", late)
    result = _json_run(capsys, str(tmp_path / "late.tum"), "--truth",
                       str(tmp_path / "truth.tum"), "--t-offset", "auto")
    assert result["t_offset_estimated"]
    assert result["t_offset_s"] == pytest.approx(0.25, abs=1e-3)


def test_evaluate_exclude_scores_only_held_out_poses(
        pair: tuple[Path, Path, Trajectory, Trajectory],
        capsys: pytest.CaptureFixture[str]) -> None:
    est, truth, estimate, _ = pair
    t0 = estimate.stamps_s[0]
    result = _json_run(capsys, str(est), "--truth", str(truth), "--exclude",
                       f"{t0:.3f}:{t0 + 6:.3f}")
    assert result["held_out_poses"] == result["matched_poses"]
    assert result["matched_poses"] == pytest.approx(len(estimate) / 2, abs=3)


def test_evaluate_plot_writes_a_png(pair: tuple[Path, Path, Trajectory, Trajectory],
                                    tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    est, truth, _, _ = pair
    world = Path(__file__).resolve().parents[2] / "datasets" / "pool" / "world.yaml"
    result = _json_run(capsys, str(est), "--truth", str(truth), "--plot",
                       str(tmp_path / "eval.png"), "--world", str(world))
    assert Path(result["plot"]).read_bytes()[:4] == b"\x89PNG"


def test_evaluate_reads_truth_and_estimate_from_bags(
        pair: tuple[Path, Path, Trajectory, Trajectory], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    from tools.bags import BagWriter

    est, truth_tum, estimate, truth = pair
    with BagWriter(tmp_path / "run.bag") as bag:
        for k in range(len(truth)):
            bag.write_pose_stamped("/drone/pose", int(truth.stamps_ns[k]), truth.pose(k), "map")
        for k in range(len(estimate)):
            stamp = int(estimate.stamps_ns[k])
            bag.write_odometry("/odometry/filtered", StateEstimate(
                stamp, estimate.pose(k), np.zeros(3), np.zeros(3)))
            bag.write_tf(stamp, [("map", "base_link", estimate.pose(k))])
    from_tum = _json_run(capsys, str(est), "--truth", str(truth_tum))
    from_bags = _json_run(capsys, str(tmp_path / "run.bag"), "--estimate-topic",
                          "/odometry/filtered", "--truth", str(tmp_path / "run.bag"),
                          "--truth-topic", "/drone/pose")
    from_tf = _json_run(capsys, str(tmp_path / "run.bag"), "--estimate-topic", "/tf",
                        "--truth", str(truth_tum))
    for result in (from_bags, from_tf):
        assert result["matched_poses"] == from_tum["matched_poses"]
        assert result["ape_translation_m"]["rmse"] == pytest.approx(
            from_tum["ape_translation_m"]["rmse"], abs=1e-7)


def test_evaluate_bag_with_several_pose_topics_asks_for_one(
        pair: tuple[Path, Path, Trajectory, Trajectory], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    from tools.bags import BagWriter

    _, truth_tum, _, truth = pair
    with BagWriter(tmp_path / "two.bag") as bag:
        for k in range(0, len(truth), 10):
            bag.write_pose_stamped("/a", int(truth.stamps_ns[k]), truth.pose(k), "map")
            bag.write_pose_stamped("/b", int(truth.stamps_ns[k]), truth.pose(k), "map")
    assert berth(["evaluate", str(tmp_path / "two.bag"), "--truth", str(truth_tum)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("berth: error: ") and err.count("\n") == 1
    assert "/a, /b" in err


@pytest.mark.parametrize("content", ["1.0 2.0 3.0\n", "not a number at all 1 2 3 4\n", ""])
def test_evaluate_bad_trajectory_file_is_a_one_line_error(
        pair: tuple[Path, Path, Trajectory, Trajectory], tmp_path: Path, content: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    _, truth, _, _ = pair
    bad = tmp_path / "bad.tum"
    bad.write_text(content)
    assert berth(["evaluate", str(bad), "--truth", str(truth)]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"berth: error: {bad}") and err.count("\n") == 1


def test_evaluate_disjoint_trajectories_is_a_one_line_error(
        pair: tuple[Path, Path, Trajectory, Trajectory], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    _, truth_path, _, truth = pair
    later = Trajectory(truth.stamps_ns + 3_600_000_000_000, truth.positions_xyz,
                       truth.orientations_quat_xyzw)
    write_tum(tmp_path / "later.tum", later)
    assert berth(["evaluate", str(tmp_path / "later.tum"), "--truth", str(truth_path)]) == 1
    assert "no estimate pose lies within the reference" in capsys.readouterr().err


def test_evaluate_rejects_a_fractional_frame_delta(
        pair: tuple[Path, Path, Trajectory, Trajectory],
        capsys: pytest.CaptureFixture[str]) -> None:
    est, truth, _, _ = pair
    assert berth(["evaluate", str(est), "--truth", str(truth), "--rpe-delta", "2.5"]) == 1
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "--rpe-delta" in err[0] and "whole number" in err[0]


def test_report_verb_prints_the_summary_and_writes_the_page(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tests.tools.test_report import docking_truth, fake_estimate
    from tools.report import write_run_dir

    truth = docking_truth(duration_s=8.0)
    estimate, health = fake_estimate(truth, np.random.default_rng(1), 0.01, [])
    write_run_dir(tmp_path / "fg", estimate, {"estimator": "fg"}, truth=truth, health=health)
    assert berth(["report", str(tmp_path / "fg"), "--out", str(tmp_path / "r.html"),
                  "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["runs"][0]["estimator"] == "fg"
    assert set(summary["runs"][0]["ape_translation_m"]) == STATS
    assert (tmp_path / "r.html").exists()


def test_evaluate_reads_a_real_tagslam_bag_as_odometry_and_as_tf(
        realdata: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = realdata / "tagslam_test" / "test_16" / "reference.bag"
    if not bag.exists():
        pytest.skip(f"{bag} not found")
    # TagSLAM publishes the same rig pose twice: as Odometry and as tf map -> cam_rig.
    result = _json_run(capsys, str(bag), "--estimate-topic", "/tf", "--tf-frames",
                       "map,cam_rig", "--truth", str(bag),
                       "--truth-topic", "/tagslam/odom/body_cam_rig")
    assert result["matched_poses"] == 297
    assert result["ape_translation_m"]["max"] < 1e-9
    assert result["ape_rotation_deg"]["max"] < 1e-6


def test_evaluate_and_report_help_show_an_example(capsys: pytest.CaptureFixture[str]) -> None:
    for verb in ("evaluate", "report"):
        with pytest.raises(SystemExit) as exit_info:
            berth([verb, "--help"])
        assert exit_info.value.code == 0
        assert f"berth {verb} " in capsys.readouterr().out
