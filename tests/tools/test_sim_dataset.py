"""The embedded default run, datasets/pool_docking: its files, and that it regenerates."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from slam.trajectory import read_tum
from tools.sim.config import TOPICS, SimConfig
from tools.sim.run import run_simulation

DATASET = Path(__file__).resolve().parents[2] / "datasets" / "pool_docking"


def _first_second(path: Path, t0_ns: int) -> dict[str, list[tuple[int, bytes]]]:
    """Return (bag time, raw bytes) per topic for bag times in the first second."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with AnyReader([path]) as reader:
        for connection, stamp, raw in reader.messages():
            if stamp < t0_ns + 1_000_000_000:
                out.setdefault(connection.topic, []).append((int(stamp), bytes(raw)))
    return out


@pytest.fixture(scope="module")
def recorded() -> dict:
    if not (DATASET / "sim.json").is_file():
        pytest.skip("datasets/pool_docking has not been generated")
    return json.loads((DATASET / "sim.json").read_text())


def test_the_embedded_run_is_a_40_s_docking_run_at_1280x720_15_hz_under_40_mb(
        recorded: dict) -> None:
    config = recorded["config"]
    assert config["scenario"] == "docking" and config["duration_s"] >= 40.0
    assert config["resolution"] == [1280, 720] and config["fps"] == 15.0
    total = sum(p.stat().st_size for p in DATASET.iterdir() if p.is_file())
    assert total <= 40 * 1024 * 1024
    for name in ("run.bag", "truth.tum", "world.yaml", "camera.yaml", "boat.yaml"):
        assert (DATASET / name).is_file(), name
    assert read_tum(DATASET / "truth.tum").duration_s >= 40.0
    assert recorded["summary"]["counts"][TOPICS["image"]] >= 600


def test_regenerating_the_first_second_of_the_embedded_run_gives_identical_messages(
        recorded: dict, tmp_path: Path) -> None:
    config = SimConfig.from_dict(recorded["config"])
    run_simulation(config, tmp_path, write_until_s=1.0)
    t0 = config.start_stamp_ns
    expected = _first_second(DATASET / config.bag_name, t0)
    actual = _first_second(tmp_path / config.bag_name, t0)
    assert set(actual) == set(expected)
    for topic, messages in expected.items():
        assert actual[topic] == messages, topic
    assert len(expected[TOPICS["image"]]) >= 14
