"""Whole runs: determinism per seed, the rig's topics and types, and the `berth sim` verb."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from planning.world import default_dataset_dir, load_world
from slam.trajectory import read_tum
from tags.camera_yaml import load_camera_info
from tools.cli.main import main as berth
from tools.sim.config import TOPICS, BagFormat, Scenario, SimConfig
from tools.sim.run import run_simulation

RIG_TYPES = {
    "/csi_cam_0/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
    "/csi_cam_0/camera_info": "sensor_msgs/msg/CameraInfo",
    "/mavros/imu/data_raw": "sensor_msgs/msg/Imu",
    "/mavros/global_position/raw/fix": "sensor_msgs/msg/NavSatFix",
    "/groundtruth/pose": "geometry_msgs/msg/PoseStamped",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/ar_pose_marker": "ar_track_alvar_msgs/msg/AlvarMarkers",
}


def _messages(path: Path, until_ns: int | None = None) -> list[tuple[str, int, bytes]]:
    """Return (topic, bag time, raw bytes) of every message, in bag order."""
    out = []
    with AnyReader([path]) as reader:
        for connection, stamp, raw in reader.messages():
            if until_ns is None or stamp < until_ns:
                out.append((connection.topic, int(stamp), bytes(raw)))
    return out


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    out = tmp_path_factory.mktemp("sim_a")
    config = SimConfig(seed=5, duration_s=1.5, resolution=(320, 180), alvar=True,
                       workers=1, progress=False)
    return out, run_simulation(config, out)


def test_two_runs_with_the_same_seed_give_identical_bag_messages(
        short_run: tuple[Path, object], tmp_path: Path) -> None:
    out, _ = short_run
    # Two render workers instead of one: frame order and pixels must not change.
    config = SimConfig(seed=5, duration_s=1.5, resolution=(320, 180), alvar=True,
                       workers=2, progress=False)
    run_simulation(config, tmp_path)
    first, second = _messages(out / "run.bag"), _messages(tmp_path / "run.bag")
    assert len(first) == len(second) > 300
    assert first == second
    assert (out / "truth.tum").read_bytes() == (tmp_path / "truth.tum").read_bytes()
    other = SimConfig(seed=6, duration_s=1.5, resolution=(320, 180), images=False,
                      progress=False)
    run_simulation(other, tmp_path / "other")
    imu_a = [m for m in first if m[0] == TOPICS["imu"]]
    imu_b = [m for m in _messages(tmp_path / "other" / "run.bag") if m[0] == TOPICS["imu"]]
    assert imu_a != imu_b


def test_the_bag_has_the_rigs_topic_names_types_and_frames(
        short_run: tuple[Path, object]) -> None:
    out, _ = short_run
    world = load_world(default_dataset_dir() / "world.yaml")
    with AnyReader([out / "run.bag"]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == RIG_TYPES
        first: dict[str, object] = {}
        accel_z = []
        for connection, _, raw in reader.messages():
            if connection.topic not in first:
                first[connection.topic] = reader.deserialize(raw, connection.msgtype)
            if connection.topic == TOPICS["imu"]:
                msg = reader.deserialize(raw, connection.msgtype)
                accel_z.append(msg.linear_acceleration.z)
    info = first[TOPICS["camera_info"]]
    assert info.distortion_model == "equidistant"
    assert (info.width, info.height) == (320, 180)
    tf = first[TOPICS["tf_static"]]
    pairs = {(t.header.frame_id, t.child_frame_id) for t in tf.transforms}
    assert pairs == {("base_link", "csi_cam_0_optical"), ("base_link", "imu_link")}
    imu = first[TOPICS["imu"]]
    assert imu.header.frame_id == "imu_link"
    # A bobbing boat that barely moves: specific force +g up on average.
    assert 9.5 < float(np.mean(accel_z)) < 10.1
    fix = first[TOPICS["gps"]]
    assert abs(fix.latitude - world.origin.latitude_deg) < 1e-3
    assert abs(fix.longitude - world.origin.longitude_deg) < 1e-3
    assert first[TOPICS["truth"]].header.frame_id == "map"
    image = first[TOPICS["image"]]
    assert bytes(image.data[:2]) == b"\xff\xd8"  # JPEG
    markers = first[TOPICS["alvar"]]
    assert markers.header.frame_id == "csi_cam_0_optical"


def test_berth_sim_writes_all_files_with_sane_content(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    out = tmp_path / "run"
    code = berth(["sim", "--scenario", "straight", "--k1", "20", "--duration", "2",
                  "--no-images", "--alvar", "--overhead", "--format", "mcap",
                  "--resolution", "640x360", "--seed", "3", "--out", str(out), "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["gains"] == [20.0, 2.0, 0.1]
    for name in ("run.mcap", "truth.tum", "world.yaml", "camera.yaml", "boat.yaml",
                 "flips.csv", "overhead.mp4", "overhead.csv", "sim.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    truth = read_tum(out / "truth.tum")
    assert len(truth) == 401  # 200 Hz over 2 s, both ends
    assert np.allclose(np.diff(truth.stamps_ns), 5_000_000)
    camera = load_camera_info(out / "camera.yaml")
    assert (camera.width, camera.height) == (640, 360)
    assert camera.K[0, 2] == pytest.approx(319.5, abs=0.01)
    overhead_rows = (out / "overhead.csv").read_text().splitlines()
    assert len(overhead_rows) == 1 + 61
    counts = summary["counts"]
    assert counts[TOPICS["imu"]] == 401 and counts[TOPICS["gps"]] == 11
    assert counts[TOPICS["truth"]] == 61 and counts[TOPICS["alvar"]] == 11
    assert TOPICS["image"] not in counts
    with AnyReader([out / "run.mcap"]) as reader:
        assert {c.topic for c in reader.connections} == set(RIG_TYPES) - {TOPICS["image"]}
    assert math.isfinite(summary["max_yaw_rate_radps"])


def test_sim_config_round_trips_through_its_json_form() -> None:
    config = SimConfig(scenario=Scenario.CIRCLE, seed=4, duration_s=12.0, alvar=True,
                       bag_format=BagFormat.MCAP, gains=(1.0, 2.0, 3.0))
    again = SimConfig.from_dict(json.loads(json.dumps(config.to_dict())))
    assert again.to_dict() == config.to_dict()
