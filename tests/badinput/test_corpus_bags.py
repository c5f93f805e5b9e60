"""Bad bags: zero-length, not a bag, cut in the header, bytes flipped, topics missing.

Made at test time from the first second of the embedded run. Each verb that reads a bag
must exit 1 with one `berth: error:` line naming the bag (and the topic, when one is
missing), and create no output. (Bags cut after their header are read, not refused:
tests/tools/test_bag_repair.py.)
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.badinput.conftest import RUN_DIR, assert_one_error, run_berth, short_bag


def _flip(start: int, stop: int) -> Callable[[bytes], bytes]:
    def apply(good: bytes) -> bytes:
        stop_at = min(stop, len(good)) if stop > 0 else len(good) + stop
        start_at = start if start >= 0 else len(good) + start
        return good[:start_at] + bytes(b ^ 0xFF for b in good[start_at:stop_at]) + good[stop_at:]
    return apply


# (case id, bytes from the good bag, needles besides the bag's name)
DAMAGE: list[tuple[str, Callable[[bytes], bytes], tuple[str, ...]]] = [
    ("zero-length", lambda good: b"", ("empty",)),
    ("text", lambda good: b"this is not a bag\n" * 20, ("not a",)),
    ("yaml", lambda good: (RUN_DIR / "world.yaml").read_bytes(), ("not a",)),
    ("random", lambda good: bytes(range(256)) * 64, ("not a",)),
    ("magic-only", lambda good: good[:13], ("no complete message",)),
    ("cut-in-file-header", lambda good: good[:40], ("no complete message",)),
    ("magic-flipped", _flip(0, 4), ("not a",)),
    # Cut, and every connection record damaged (found by the fuzzer: a KeyError, then).
    ("cut-with-damaged-connections",
     lambda good: good[: len(good) * 6 // 10].replace(b"md5sum=", b"md5sux="),
     ("no complete message",)),
    ("mcap-magic-then-garbage", lambda good: b"\x89MCAP0\r\n" + bytes(range(256)) * 8,
     ("not readable",)),
]

# detect needs images; replay fuses what the bag has (see choose_fusion) and says so in
# metrics.json "fused", checked by the test after this one.
MISSING: list[tuple[str, tuple[str, ...], tuple[str, ...]]] = [
    ("no-images", ("/csi_cam_0/image_raw/compressed", "/ar_pose_marker"), ("image",)),
    ("no-camera-topics", ("/csi_cam_0/image_raw/compressed", "/csi_cam_0/camera_info",
                          "/ar_pose_marker"), ("image",)),
]


@pytest.fixture(scope="module")
def good_bag(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """Return the bytes of the embedded run's first second, as a ROS1 bag."""
    return short_bag(tmp_path_factory.mktemp("bags") / "run.bag", duration_s=1.0).read_bytes()


def _verbs(bag: Path, out: Path) -> dict[str, list[str]]:
    return {
        "replay": ["replay", str(bag), "--no-mcap", "--out", str(out)],
        "detect": ["detect", str(bag), "--draw", str(out), "--json"],
        "evaluate": ["evaluate", str(RUN_DIR / "truth.tum"), "--truth", str(bag),
                     "--plot", str(out)],
        "bag-repair": ["bag", "repair", str(bag), str(out)],
        "map": ["map", str(bag), "--anchor-tags", "0", "--out", str(out)],
    }


VERBS = ["replay", "detect", "evaluate", "bag-repair", "map"]


@pytest.mark.parametrize("verb", VERBS)
@pytest.mark.parametrize(("damage", "needles"),
                         [pytest.param(d, n, id=c) for c, d, n in DAMAGE])
def test_a_damaged_bag_is_refused(verb: str, damage: Callable[[bytes], bytes],
                                  needles: tuple[str, ...], good_bag: bytes, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "bad.bag"
    bag.write_bytes(damage(good_bag))
    out = tmp_path / "out"
    code, lines = run_berth(_verbs(bag, out)[verb], capsys)
    assert_one_error(code, lines, str(bag), *needles)
    assert not out.exists()


@pytest.mark.parametrize("verb", ["detect"])
@pytest.mark.parametrize(("drop", "needles"), [pytest.param(d, n, id=c) for c, d, n in MISSING])
def test_a_bag_without_a_needed_topic_is_refused(verb: str, drop: tuple[str, ...],
                                                 needles: tuple[str, ...], tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    bag = short_bag(tmp_path / "bad.bag", duration_s=0.5, drop_topics=drop)
    out = tmp_path / "out"
    code, lines = run_berth(_verbs(bag, out)[verb], capsys)
    assert_one_error(code, lines, str(bag), *needles)
    assert not out.exists()


@pytest.mark.parametrize(("drop", "absent"), [
    pytest.param(("/csi_cam_0/image_raw/compressed", "/ar_pose_marker"), "tags", id="no-images"),
    pytest.param(("/mavros/imu/data_raw",), "imu", id="no-imu"),
])
def test_replay_of_a_bag_missing_a_sensor_says_what_it_fused(
        drop: tuple[str, ...], absent: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    bag = short_bag(tmp_path / "partial.bag", duration_s=0.5, drop_topics=drop)
    out = tmp_path / "out"
    code, _ = run_berth(_verbs(bag, out)["replay"] + ["--json"], capsys)
    assert code == 0
    fused = json.loads((out / "metrics.json").read_text())["fused"].split("+")
    assert absent not in fused and fused


def test_a_bag_with_a_damaged_index_is_read_with_one_warning(
        good_bag: bytes, tmp_path: Path, caplog: pytest.LogCaptureFixture,
        capsys: pytest.CaptureFixture[str]) -> None:
    # The index lives at the end of a ROS1 bag: damaged, the records before it still hold
    # every message, and the scan that reads cut-off bags recovers them.
    bag = tmp_path / "bad.bag"
    bag.write_bytes(_flip(-300, 0)(good_bag))
    out = tmp_path / "out"
    with caplog.at_level("WARNING"):
        code, _ = run_berth(["detect", str(bag), "--json"], capsys)
    warnings = [r.getMessage() for r in caplog.records if "recovered" in r.getMessage()]
    assert code == 0 and len(warnings) == 1 and str(bag) in warnings[0], warnings
    assert not out.exists()
