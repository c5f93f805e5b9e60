"""berth replay with odometry, GPS and IMU and no tags: real (robot_localization) and synthetic."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gtsam
import numpy as np
import pytest

from planning.world import GeoOrigin
from slam.trajectory import Trajectory, read_tum, write_tum
from tags.types import GpsFix, ImuSample, StateEstimate
from tools.bags import BagSource, BagWriter, TopicKind
from tools.cli.main import main as berth
from tools.sim.sensors import map_to_geodetic

ROOT = Path(__file__).resolve().parents[2]
TEST2 = ROOT / ".." / "shared" / "realdata" / "robot_localization" / "test2.bag"
# robot_localization's test/test_ekf_localization_node_bag2.yaml (ROS 2 branch): their
# EKF fusing odom vx, vy, vz, vyaw and IMU attitude, rates and accelerations.
RL_FINAL_M = np.array([1.0206, 3.4292, 0.7419])
RL_TOLERANCE_M = 0.1383

needs_test2 = pytest.mark.skipif(not TEST2.exists(), reason="shared realdata not present")


def _final_position(out: Path) -> np.ndarray:
    trajectory = read_tum(out / "estimate.tum")
    return np.asarray(trajectory.pose(len(trajectory) - 1).translation())


@needs_test2
@pytest.mark.slow
def test_ekf_reproduces_robot_localizations_final_position_on_test2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ekf"
    assert berth(["replay", str(TEST2), "--estimator", "ekf", "--platform", "free",
                  "--no-mcap", "--json", "--out", str(out)]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["fused"] == "imu,odom"
    assert metrics["tag_observations"] == 0
    error_m = float(np.linalg.norm(_final_position(out) - RL_FINAL_M))
    # ~2 mm in practice; their own test allows 0.1383 m.
    assert error_m < RL_TOLERANCE_M / 4


@needs_test2
@pytest.mark.slow
def test_fg_reproduces_robot_localizations_final_position_on_test2(tmp_path: Path) -> None:
    out = tmp_path / "fg"
    assert berth(["replay", str(TEST2), "--estimator", "fg", "--platform", "free",
                  "--no-mcap", "--json", "--out", str(out)]) == 0
    assert float(np.linalg.norm(_final_position(out) - RL_FINAL_M)) < RL_TOLERANCE_M


@needs_test2
def test_fusing_only_the_imu_on_test2_drifts_far_from_the_odometry_answer(tmp_path: Path) -> None:
    # Guards the test above: without odometry the same bag cannot land near their answer.
    out = tmp_path / "ekf"
    assert berth(["replay", str(TEST2), "--estimator", "ekf", "--platform", "free",
                  "--fuse", "imu", "--no-mcap", "--json", "--max-duration", "20",
                  "--out", str(out)]) == 0
    odometry = tmp_path / "odom"
    assert berth(["replay", str(TEST2), "--estimator", "ekf", "--platform", "free",
                  "--no-mcap", "--json", "--max-duration", "20", "--out", str(odometry)]) == 0
    gap_m = np.linalg.norm(_final_position(out) - _final_position(odometry))
    assert gap_m > 1.0


def test_odometry_twist_reads_back_in_the_child_frame(tmp_path: Path) -> None:
    bag = tmp_path / "odom.bag"
    T = gtsam.Pose3(gtsam.Rot3.Yaw(math.pi / 2), np.array([1.0, 2.0, 0.0]))
    with BagWriter(bag) as writer:
        writer.write_odometry("/wheel/odom", StateEstimate(
            1_000_000_000, T, np.array([0.0, 1.5, 0.0]), np.array([0.0, 0.0, 0.3])),
            frame_id="odom")
    source = BagSource(bag, kinds=(TopicKind.ODOMETRY,))
    (item,) = list(source.records())
    assert item.kind is TopicKind.ODOMETRY and item.record.child_frame_id == "base_link"
    # map velocity +y with the body yawed +90 deg is body +x
    np.testing.assert_allclose(item.record.linear_mps, [1.5, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(item.record.angular_radps, [0.0, 0.0, 0.3])
    np.testing.assert_allclose(item.record.T_odom_child.translation(), [1.0, 2.0, 0.0])


# ---- a synthetic ground robot: odometry + GPS + IMU, no tags ------------------------------

_ORIGIN = GeoOrigin(48.4634, -123.3117, 20.0, 90.0)
_SPEED_MPS = 1.0
_YAW_RATE_RADPS = 0.2
# A wheel-radius error: odometry alone drifts 5 % of the distance.
_ODOMETRY_SCALE = 1.05


def _circle_pose(t_s: float) -> gtsam.Pose3:
    # A circle of radius v / w starting at the origin heading +x (map = ENU).
    radius = _SPEED_MPS / _YAW_RATE_RADPS
    yaw = _YAW_RATE_RADPS * t_s
    return gtsam.Pose3(gtsam.Rot3.Yaw(yaw),
                       np.array([radius * math.sin(yaw), radius * (1 - math.cos(yaw)), 0.0]))


@pytest.fixture(scope="module")
def ground_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("ground")
    rng = np.random.default_rng(7)  # development seed
    duration_s = 20.0
    stamps = []
    with BagWriter(folder / "run.bag") as writer:
        for i in range(int(duration_s * 100) + 1):
            t_s = i * 0.01
            stamp_ns = 1_000_000_000 + round(t_s * 1e9)
            # specific force: centripetal v w toward +y body, gravity up
            writer.write_imu("/imu/data", ImuSample(
                stamp_ns, np.array([0.0, _SPEED_MPS * _YAW_RATE_RADPS, 9.80665])
                + rng.normal(0, 0.02, 3), np.array([0.0, 0.0, _YAW_RATE_RADPS])
                + rng.normal(0, 0.002, 3)), "base_link")
            if i % 2 == 0:
                pose = _circle_pose(t_s)
                velocity_map = np.asarray(pose.rotation().matrix()) @ np.array(
                    [_SPEED_MPS * (_ODOMETRY_SCALE + rng.normal(0, 0.02)), 0.0, 0.0])
                writer.write_odometry("/odom", StateEstimate(
                    stamp_ns, pose, velocity_map, np.array([0.0, 0.0, _YAW_RATE_RADPS])),
                    frame_id="odom")
                stamps.append(stamp_ns)
            if i % 20 == 0:
                noisy = np.asarray(_circle_pose(t_s).translation()) + \
                    rng.normal(0, [0.5, 0.5, 1.0])
                lat, lon, alt = map_to_geodetic(noisy[None, :], _ORIGIN)[0]
                writer.write_navsatfix("/fix", GpsFix(
                    stamp_ns, float(lat), float(lon), float(alt),
                    np.diag([0.25, 0.25, 1.0])), "gps")
    write_tum(folder / "truth.tum", Trajectory.from_poses(
        stamps, [_circle_pose((s - 1_000_000_000) * 1e-9) for s in stamps]))
    (folder / "world.yaml").write_text(
        "origin: {latitude: 48.4634, longitude: -123.3117, altitude: 20.0, map_x_bearing: 90.0}\n")
    return folder


def _rmse(run: Path, estimator: str, fuse: str, out: Path,
          capsys: pytest.CaptureFixture[str]) -> float:
    assert berth(["replay", str(run / "run.bag"), "--estimator", estimator, "--fuse", fuse,
                  "--platform", "free", "--no-mcap", "--json", "--out", str(out)]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["fused"] == ",".join(sorted(fuse.split(",")))
    assert metrics["gps_origin"].endswith("world.yaml:origin") == ("gps" in fuse)
    assert metrics["matched_poses"] > 150
    return float(metrics["ape_translation_m"]["rmse"])


@pytest.mark.parametrize("estimator", ["ekf", "fg"])
def test_odometry_gps_and_imu_without_tags_beat_each_alone_on_a_circle(
        ground_run: Path, estimator: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    everything = _rmse(ground_run, estimator, "imu,odom,gps", tmp_path / "all", capsys)
    # odometry drifts 5 % of the distance; GPS is 0.5 m per axis
    dead_reckoning = _rmse(ground_run, estimator, "imu,odom", tmp_path / "odom", capsys)
    gps = _rmse(ground_run, estimator, "imu,gps", tmp_path / "gps", capsys)
    assert dead_reckoning > 0.3 and gps < 0.6
    assert everything < 0.25 and everything < 0.6 * min(dead_reckoning, gps)


def test_without_a_world_origin_map_is_enu_about_the_first_fix(
        ground_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "run.bag"
    bag.symlink_to(ground_run / "run.bag")
    out = tmp_path / "out"
    assert berth(["replay", str(bag), "--estimator", "ekf", "--platform", "free",
                  "--no-mcap", "--json", "--out", str(out)]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["gps_origin"].startswith("first fix at 1.000")
    start = np.asarray(read_tum(out / "estimate.tum").pose(0).translation())
    np.testing.assert_allclose(start, 0.0, atol=1e-6)


@pytest.mark.parametrize("estimator", ["ekf", "fg"])
def test_odometry_alone_dead_reckons_the_circle_to_its_scale_error(
        ground_run: Path, estimator: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    # No IMU: fg chains BetweenFactorPose3s of the integrated twist, the EKF turns with
    # the odometry's yaw rate. The 5 % scale error alone leaves ~0.4 m RMS over 20 m.
    rmse = _rmse(ground_run, estimator, "odom", tmp_path, capsys)
    assert 0.2 < rmse < 0.6
