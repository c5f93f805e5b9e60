"""The embedded default run, datasets/pool_docking: its files, and that it regenerates."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from slam.trajectory import read_tum
from tools.sim.config import TOPICS, SimConfig
from tools.sim.photometric import decode_jpeg
from tools.sim.run import run_simulation

DATASET = Path(__file__).resolve().parents[2] / "datasets" / "pool_docking"
# Tolerance on a regenerated frame's decoded pixels (grey levels, per BGR sample). Measured:
# forcing OpenCV onto its SSE3 baseline (OPENCV_CPU_DISABLE=AVX,AVX2,FMA3,POPCNT) changes 5
# of the first 15 frames by at most 2 levels in at most 236 of 2.76 M samples (mean 1.2e-4);
# a wrong noise seed, pose or exposure moves the mean by whole levels.
_MAX_PIXEL_DIFF = 2
_MEAN_PIXEL_DIFF = 1e-3
_DIFFERING_SAMPLE_FRACTION = 5e-4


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


def _image_messages(path: Path, t0_ns: int) -> list[tuple[int, int, int, str, str, bytes]]:
    """Return (bag time, header sec, nanosec, frame id, format, JPEG) for the first second."""
    out = []
    with AnyReader([path]) as reader:
        connections = [c for c in reader.connections if c.topic == TOPICS["image"]]
        for connection, stamp, raw in reader.messages(connections=connections):
            if stamp < t0_ns + 1_000_000_000:
                msg = reader.deserialize(raw, connection.msgtype)
                out.append((int(stamp), msg.header.stamp.sec, msg.header.stamp.nanosec,
                            msg.header.frame_id, msg.format, bytes(msg.data)))
    return out


def test_regenerating_the_first_second_of_the_embedded_run_gives_the_same_messages(
        recorded: dict, tmp_path: Path) -> None:
    """Regenerate the first second: same messages, images equal within 2 grey levels.

    Every non-image message must be byte-identical, and so must each image message's
    stamps, frame id and format; the JPEG payload is compared on its decoded pixels.
    Why not its bytes: the encoder (OpenCV 5's bundled libjpeg-turbo 3.1) is bit-exact
    across cv2.setNumThreads(1/2/8), OPENCV_CPU_DISABLE and libjpeg-turbo's
    JSIMD_FORCENONE/JSIMD_FORCESSE2, but its input is not: the float renderer runs
    OpenCV kernels (GaussianBlur, resize, randn) that OpenCV dispatches at run time on the
    CPU's SIMD level (SSE3 baseline; AVX2/FMA3/AVX-512 where present), and each rounds
    float32 differently. A last-ulp change that crosses a quantisation step alters a few
    pixels by 1-2 levels, and the entropy-coded bytes change from there (on this AVX2-only
    EPYC, frame 3 differs from the committed one at byte 5294: 236 samples, max 2 levels).
    """
    config = SimConfig.from_dict(recorded["config"])
    run_simulation(config, tmp_path, write_until_s=1.0)
    t0 = config.start_stamp_ns
    expected = _first_second(DATASET / config.bag_name, t0)
    actual = _first_second(tmp_path / config.bag_name, t0)
    assert set(actual) == set(expected)
    for topic, messages in expected.items():
        if topic != TOPICS["image"]:
            assert actual[topic] == messages, topic
    expected_images = _image_messages(DATASET / config.bag_name, t0)
    actual_images = _image_messages(tmp_path / config.bag_name, t0)
    assert len(expected_images) >= 14 and len(actual_images) == len(expected_images)
    for index, (want, got) in enumerate(zip(expected_images, actual_images, strict=True)):
        assert got[:5] == want[:5], f"frame {index}: stamps, frame id or format differ"
        diff = np.abs(decode_jpeg(got[5]).astype(np.int16) - decode_jpeg(want[5]))
        assert diff.max() <= _MAX_PIXEL_DIFF, f"frame {index}: max diff {diff.max()}"
        assert diff.mean() <= _MEAN_PIXEL_DIFF, f"frame {index}: mean diff {diff.mean()}"
        assert np.count_nonzero(diff) <= _DIFFERING_SAMPLE_FRACTION * diff.size, index
