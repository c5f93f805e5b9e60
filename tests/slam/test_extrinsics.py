"""Extrinsics and time-offset calibration against synthetic truth and the embedded run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gtsam
import numpy as np
import pytest

from slam.extrinsics import CameraFix, ExtrinsicsConfig, estimate_extrinsics, robust_pose_mean
from slam.trajectory import Trajectory, read_tum
from tags.rig import load_rig
from tags.types import Pose3

DATASET = Path(__file__).resolve().parents[2] / "datasets" / "pool_docking"
START_NS = 1_639_008_000_000_000_000


def _base_pose(t_s: float) -> Pose3:
    # A boat on a slow circle, yawing with it, rolling and pitching a little on the waves.
    yaw = 0.3 * t_s
    rotation = gtsam.Rot3.Ypr(yaw, 0.05 * math.sin(2.1 * t_s), 0.08 * math.sin(1.3 * t_s))
    position = np.array([1.5 * math.cos(yaw), 1.5 * math.sin(yaw), 0.02 * math.sin(0.9 * t_s)])
    return gtsam.Pose3(rotation, position)


def _errors(estimate: Pose3, expected: Pose3) -> tuple[float, float]:
    delta = expected.between(estimate)
    return (float(np.linalg.norm(delta.translation())),
            math.degrees(float(np.linalg.norm(gtsam.Rot3.Logmap(delta.rotation())))))


def _synthetic(offset_s: float, rng: np.random.Generator) -> tuple[list[CameraFix], Trajectory,
                                                                    Pose3]:
    T_base_cam = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.uniform(-0.3, 0.3, 3))
    truth_s = np.arange(0.0, 20.0, 0.005)
    truth = Trajectory.from_poses((START_NS + np.round(truth_s * 1e9)).astype(np.int64),
                                  [_base_pose(float(t)) for t in truth_s])
    fixes = []
    camera_s = np.arange(1.0, 19.0, 1.0 / 15.0)
    outliers = set(rng.choice(len(camera_s), size=8, replace=False).tolist())
    for i, t in enumerate(camera_s):
        noise = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(scale=math.radians(0.1), size=3)),
                            rng.normal(scale=0.002, size=3))
        if i in outliers:  # a flipped PnP branch: tens of degrees and centimetres off
            noise = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(scale=0.5, size=3)),
                                rng.normal(scale=0.1, size=3))
        T_map_cam = _base_pose(float(t) + offset_s).compose(T_base_cam).compose(noise)
        fixes.append(CameraFix(START_NS + round(t * 1e9), T_map_cam, 0.3))
    return fixes, truth, T_base_cam


def test_robust_mean_ignores_gross_outliers() -> None:
    rng = np.random.default_rng(3)
    true = gtsam.Pose3(gtsam.Rot3.Ypr(0.4, -0.2, 1.0), np.array([0.2, 0.0, 0.1]))
    samples = [true.compose(gtsam.Pose3.Expmap(rng.normal(scale=1e-3, size=6)))
               for _ in range(40)]
    samples += [true.compose(gtsam.Pose3.Expmap(rng.normal(scale=0.5, size=6)))
                for _ in range(6)]
    mean, inliers = robust_pose_mean(samples)
    translation_m, rotation_deg = _errors(mean, true)
    assert translation_m < 1e-3 and rotation_deg < 0.05
    assert not np.any(inliers[40:])


@pytest.mark.parametrize("offset_s", [0.0, 0.137, -0.31])
def test_synthetic_truth_recovers_extrinsics_and_time_offset(offset_s: float) -> None:
    fixes, truth, T_base_cam = _synthetic(offset_s, np.random.default_rng(7))
    result = estimate_extrinsics(fixes, truth)
    translation_m, rotation_deg = _errors(result.T_base_cam, T_base_cam)
    assert translation_m < 0.005
    assert rotation_deg < 0.2
    assert result.time_offset_s == pytest.approx(offset_s, abs=0.005)
    assert result.frames_rejected >= 8
    assert result.frames_used >= len(fixes) - 20


@pytest.fixture(scope="module")
def embedded_fixes() -> list[CameraFix]:
    from tools.cli.extrinsics import camera_fixes_from_bag

    fixes, decoded = camera_fixes_from_bag(DATASET / "run.bag", every=3, max_duration_s=8.0)
    assert decoded >= 35
    return fixes


def test_embedded_run_recovers_the_simulator_extrinsics_with_no_time_offset(
        embedded_fixes: list[CameraFix]) -> None:
    result = estimate_extrinsics(embedded_fixes, read_tum(DATASET / "truth.tum"))
    translation_m, rotation_deg = _errors(result.T_base_cam,
                                          load_rig(DATASET / "boat.yaml").T_base_cam)
    assert translation_m < 0.01
    assert rotation_deg < 0.5
    assert result.time_offset_s == pytest.approx(0.0, abs=0.01)
    assert result.frames_used >= 20


def test_truth_stamped_late_gives_a_positive_offset(embedded_fixes: list[CameraFix]) -> None:
    # Truth stamps + 0.1 s: the pose at camera time t is in the truth at t + 0.1 s, and
    # the convention t_truth = t_camera + offset makes the offset +0.1 s.
    truth = read_tum(DATASET / "truth.tum")
    late = Trajectory(truth.stamps_ns + 100_000_000, truth.positions_xyz,
                      truth.orientations_quat_xyzw)
    result = estimate_extrinsics(embedded_fixes, late, ExtrinsicsConfig(search_s=0.3))
    assert result.time_offset_s == pytest.approx(0.1, abs=0.01)
    translation_m, rotation_deg = _errors(result.T_base_cam,
                                          load_rig(DATASET / "boat.yaml").T_base_cam)
    assert translation_m < 0.01 and rotation_deg < 0.5


def test_cli_prints_json_and_writes_a_loadable_boat_yaml(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli.main import main

    out = tmp_path / "boat.yaml"
    code = main(["extrinsics", str(DATASET / "run.bag"), "--truth", str(DATASET / "truth.tum"),
                 "--every", "5", "--max-duration", "5", "--search", "0.1", "--out", str(out),
                 "--json"])
    assert code == 0
    payload = json.loads(capsys.readouterr().out)
    for key in ("T_base_cam", "time_offset_s", "frames_used", "frames_rejected",
                "residual_translation_m", "residual_rotation_deg", "difference_translation_m",
                "difference_rotation_deg"):
        assert key in payload
    rig = load_rig(out)
    written = np.asarray(rig.T_base_cam.translation())
    assert np.allclose(written, payload["T_base_cam"]["translation"], atol=1e-8)
    assert payload["difference_translation_m"] < 0.01


def test_cli_without_truth_is_a_one_line_error(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli.main import main

    missing = tmp_path / "none.tum"
    code = main(["extrinsics", str(DATASET / "run.bag"), "--truth", str(missing)])
    assert code == 1
    assert capsys.readouterr().err.startswith("berth: error: ")
