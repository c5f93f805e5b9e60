"""Bad inputs that once gave exit 0 and a wrong result now stop with one line naming them."""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.badinput.conftest import RUN_DIR, assert_one_error, run_berth, run_folder
from tools.bags import BagSource, TopicKind
from tools.bags.reader import IMU_MAX_BAD_IN_ROW

IMU_TOPIC = "/mavros/imu/data_raw"


def _replay(bag: Path, out: Path, *extra: str) -> list[str]:
    return ["replay", str(bag), "--no-mcap", "--max-duration", "2", "--out", str(out), *extra]


def _fx(value: float) -> Any:
    def edit(topic: str, msg: Any, bag_ns: int) -> tuple[Any, int]:
        if topic.endswith("camera_info"):
            K = msg.K.copy()
            K[0] = value
            msg = dataclasses.replace(msg, K=K)
        return msg, bag_ns
    return edit


def _imu_value(value: float) -> Any:
    def edit(topic: str, msg: Any, bag_ns: int) -> tuple[Any, int]:
        if topic == IMU_TOPIC:
            accel = dataclasses.replace(msg.linear_acceleration, x=value)
            msg = dataclasses.replace(msg, linear_acceleration=accel)
        return msg, bag_ns
    return edit


def _reversed_imu_stamps() -> Any:
    """Mirror the IMU header stamps about the middle of the 2 s clip (bag time kept)."""
    first: list[int] = []

    def edit(topic: str, msg: Any, bag_ns: int) -> tuple[Any, int]:
        if topic == IMU_TOPIC:
            stamp = msg.header.stamp
            stamp_ns = stamp.sec * 10**9 + stamp.nanosec
            first.append(first[0] if first else stamp_ns)
            mirrored_ns = 2 * first[0] + 2 * 10**9 - stamp_ns
            stamp = dataclasses.replace(stamp, sec=mirrored_ns // 10**9,
                                        nanosec=mirrored_ns % 10**9)
            msg = dataclasses.replace(msg, header=dataclasses.replace(msg.header, stamp=stamp))
        return msg, bag_ns
    return edit


@pytest.mark.parametrize(("fx", "said"), [(-458.0, "fx=-458"), (0.0, "fx=0"),
                                          (math.nan, "must be finite, got [nan, 0, 639.5")])
def test_a_bag_camera_info_with_a_bad_fx_is_refused_naming_topic_and_value(
        fx: float, said: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = run_folder(tmp_path / "run", edit=_fx(fx))
    out = tmp_path / "out"
    code, lines = run_berth(_replay(bag, out), capsys)
    assert_one_error(code, lines, str(bag), "/csi_cam_0/camera_info", said)
    assert not out.exists()


@pytest.mark.parametrize(("fx", "said"), [("-458.0", "fx=-458"), ("0.0", "fx=0"),
                                          (".nan", "must be finite")])
def test_a_camera_yaml_with_a_bad_focal_length_is_refused(
        fx: str, said: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    camera = tmp_path / "camera.yaml"
    text = (RUN_DIR / "camera.yaml").read_text()
    fx_text = text.split("data: [")[1].split(",")[0]
    camera.write_text(text.replace(f"data: [{fx_text},", f"data: [{fx},", 1))
    out = tmp_path / "out"
    code, lines = run_berth(_replay(RUN_DIR / "run.bag", out, "--camera", str(camera)), capsys)
    assert_one_error(code, lines, str(camera), "camera_matrix", said)
    assert not out.exists()


@pytest.mark.parametrize(("value", "why"), [(math.nan, "non-finite"), (1e30, "absurd")])
def test_a_broken_imu_is_one_line_naming_topic_and_time_not_gtsam_text(
        value: float, why: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = run_folder(tmp_path / "run", edit=_imu_value(value))
    out = tmp_path / "out"
    code, lines = run_berth(_replay(bag, out), capsys)
    line = assert_one_error(code, lines, str(bag), IMU_TOPIC, "bag time 16390080", why,
                            "nan" if math.isnan(value) else "1e+30")
    assert "GTSAM" not in line and "Indeterminate" not in line
    assert not out.exists()


def test_imu_stamps_in_reverse_order_are_refused_saying_at_which_time(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = run_folder(tmp_path / "run", edit=_reversed_imu_stamps())
    out = tmp_path / "out"
    code, lines = run_berth(_replay(bag, out), capsys)
    assert_one_error(code, lines, str(bag), IMU_TOPIC, "non-monotonic", " s after ")
    assert not out.exists()


def test_sporadic_bad_imu_samples_are_skipped_and_counted_not_fatal(tmp_path: Path) -> None:
    # The glitch a real driver makes now and then (every 10th sample here, more than
    # IMU_MAX_BAD_IN_ROW in all but never in a row): the run can honestly continue.
    seen: list[int] = []

    def every_tenth_nan(topic: str, msg: Any, bag_ns: int) -> tuple[Any, int]:
        if topic == IMU_TOPIC:
            seen.append(bag_ns)
            if len(seen) % 10 == 0:
                return _imu_value(math.nan)(topic, msg, bag_ns)
        return msg, bag_ns
    bag = run_folder(tmp_path / "run", edit=every_tenth_nan, duration_s=0.5)
    source = BagSource(bag, kinds=(TopicKind.IMU,))
    samples = list(source.records())
    bad = len(seen) // 10
    assert bad > IMU_MAX_BAD_IN_ROW
    assert source.stats[f"nan:{IMU_TOPIC}"] == bad
    assert len(samples) == len(seen) - bad


def test_a_truth_topic_the_bag_lacks_is_refused_not_replaced(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = run_folder(tmp_path / "run")
    out = tmp_path / "out"
    code, lines = run_berth(_replay(bag, out, "--truth-topic", "/drone/pose"), capsys)
    assert_one_error(code, lines, str(bag), "'/drone/pose'", "/groundtruth/pose")
    assert not out.exists()


@pytest.mark.parametrize("size", ["-0.12", "0", ".nan"])
def test_a_bad_tag_size_in_world_yaml_is_refused(
        size: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = run_folder(tmp_path / "run", duration_s=0.5)
    world = bag.parent / "world.yaml"
    world.write_text(world.read_text().replace("size: 0.12", f"size: {size}", 1))
    out = tmp_path / "out"
    code, lines = run_berth(_replay(bag, out), capsys)
    assert_one_error(code, lines, str(world), "tags[1].size")
    assert not out.exists()


@pytest.mark.parametrize(("argv", "flag", "value"), [
    (["replay", "{bag}", "--max-duration", "-1"], "--max-duration", "-1"),
    (["replay", "{bag}", "--fuse-truth-segments", "0"], "--fuse-truth-segments", "0"),
    (["replay", "{bag}", "--max-duration", "nan"], "--max-duration", "nan"),
    (["evaluate", "{truth}", "--truth", "{truth}", "--max-gap", "-0.2"], "--max-gap", "-0.2"),
    (["evaluate", "{truth}", "--truth", "{truth}", "--t-offset-search", "inf"],
     "--t-offset-search", "inf"),
    (["detect", "{bag}", "--no-world", "--size", "-0.1"], "--size", "-0.1"),
    (["map", "{bag}", "--anchor-tags", "1", "--tag-size", "0", "--out", "{out}/w.yaml"],
     "--tag-size", "0"),
    (["sim", "--duration", "-5", "--out", "{out}"], "--duration", "-5"),
    (["sim", "--fps", "0", "--out", "{out}"], "--fps", "0"),
])
def test_negative_zero_or_non_finite_option_values_are_one_line_errors(
        argv: list[str], flag: str, value: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    names = {"bag": str(RUN_DIR / "run.bag"), "truth": str(RUN_DIR / "truth.tum"),
             "out": str(out)}
    code, lines = run_berth([a.format(**names) for a in argv], capsys)
    assert_one_error(code, lines, flag, f"got {value}")
    assert not out.exists()


def test_a_refused_imu_prints_one_stderr_line_from_the_real_command(tmp_path: Path) -> None:
    # In-process runs capture logging apart; the real command must not warn first.
    bag = run_folder(tmp_path / "run", edit=_imu_value(math.nan), duration_s=0.5)
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "tools.cli.main", *_replay(bag, out)],
                          capture_output=True, text=True, timeout=120, check=False,
                          env={**os.environ, "PYTHONPATH": str(RUN_DIR.parents[1])})
    assert done.returncode == 1
    assert done.stderr.count("\n") == 1 and done.stderr.startswith("berth: error:"), done.stderr
    assert IMU_TOPIC in done.stderr and "nan" in done.stderr
    assert not out.exists()


def test_sporadic_bad_imu_samples_are_still_warned_about(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    seen: list[int] = []

    def every_tenth_nan(topic: str, msg: Any, bag_ns: int) -> tuple[Any, int]:
        if topic == IMU_TOPIC:
            seen.append(bag_ns)
            if len(seen) % 10 == 0:
                return _imu_value(math.nan)(topic, msg, bag_ns)
        return msg, bag_ns
    bag = run_folder(tmp_path / "run", edit=every_tenth_nan, duration_s=0.3)
    with caplog.at_level(logging.WARNING):
        list(BagSource(bag, kinds=(TopicKind.IMU,)).records())
    warnings = [r.getMessage() for r in caplog.records if "first nan" in r.getMessage()]
    assert len(warnings) == 1 and IMU_TOPIC in warnings[0]
