"""An interrupted `berth replay` keeps what it did: SIGINT, SIGTERM and kill -9.

Each test runs the real embedded run (detection on its images, ~3x realtime, so the
40 s bag takes longer than the few seconds the tests let it run), waits until the
streamed estimate.tum holds `_RUN_BAG_S` of bag, then signals it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from slam.trajectory import read_tum
from tests.badinput.conftest import RUN_BAG, RUN_DIR
from tools.bags import BagSource
from tools.report.rundir import read_health_csv

_RUN_BAG_S = 2.0  # bag seconds on disk before the signal
_KILL_LOSS_MAX_S = 1.0  # wall seconds of work a kill -9 may lose
_WATCH_S = 2.0  # how long the on-disk staleness is watched before the kill


def _start(out: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONPATH": str(RUN_DIR.parents[1])}
    return subprocess.Popen(
        [sys.executable, "-m", "tools.cli.main", "replay", str(RUN_BAG), "--out", str(out),
         "--detections", "images"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)


def _streamed_span_s(path: Path) -> float:
    """Return the bag seconds the streamed estimate.tum holds (0 until it has two rows)."""
    try:
        rows = [line.split()[0] for line in path.read_text().splitlines()
                if line and not line.startswith("#")]
    except FileNotFoundError:
        return 0.0
    return float(rows[-1]) - float(rows[0]) if len(rows) >= 2 else 0.0


def _wait_for_progress(process: subprocess.Popen[bytes], estimate: Path) -> float:
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        assert process.poll() is None, "replay ended before it could be interrupted"
        span_s = _streamed_span_s(estimate)
        if span_s >= _RUN_BAG_S:
            return span_s
        time.sleep(0.05)
    process.kill()
    pytest.fail(f"{estimate}: streamed estimate never reached {_RUN_BAG_S} s of bag")


def _no_hidden_files(out: Path) -> None:
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []


@pytest.mark.parametrize(("signum", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_the_replay_and_keeps_the_part_that_ran(
        tmp_path: Path, signum: int, code: int) -> None:
    out = tmp_path / "out"
    process = _start(out)
    span_before_s = _wait_for_progress(process, out / "estimate.tum")
    process.send_signal(signum)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == code, stderr.decode()
    assert "interrupted" in stderr.decode()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["interrupted"] is True
    estimate = read_tum(out / "estimate.tum")
    span_s = float(estimate.stamps_s[-1] - estimate.stamps_s[0])
    # Up to where the signal came: at least what was on disk then, at most ~1 s of wall
    # (3 s of bag) later, and it is what metrics.json scored.
    assert span_before_s - 0.1 <= span_s <= span_before_s + 3.0
    assert abs(metrics["duration_s"] - span_s) < 0.5
    assert metrics["matched_poses"] >= 0.9 * len(estimate)
    assert len(read_health_csv(out / "health.csv")) >= len(estimate)
    # estimate.mcap was finished, not left as a hidden staging folder.
    mcap = BagSource([out / "estimate.mcap"])
    assert mcap.inventory.duration_s > 0
    _no_hidden_files(out)


def test_kill_9_leaves_a_readable_estimate_up_to_the_last_second(tmp_path: Path) -> None:
    out = tmp_path / "out"
    process = _start(out)
    estimate_path = out / "estimate.tum"
    _wait_for_progress(process, estimate_path)
    # What a kill at any moment would lose: the wall time since estimate.tum last grew,
    # watched for longer than one flush of a buffered (8 KiB) writer takes at this rate.
    worst_stale_s = 0.0
    watch_until = time.monotonic() + _WATCH_S
    while time.monotonic() < watch_until:
        assert process.poll() is None, "replay ended before the kill"
        stale_s = (time.time_ns() - estimate_path.stat().st_mtime_ns) * 1e-9
        worst_stale_s = max(worst_stale_s, stale_s)
        time.sleep(0.02)
    killed_ns = time.time_ns()
    process.send_signal(signal.SIGKILL)
    process.communicate(timeout=30)
    assert process.returncode == -signal.SIGKILL
    estimate = read_tum(estimate_path)
    assert float(estimate.stamps_s[-1] - estimate.stamps_s[0]) >= _RUN_BAG_S
    loss_s = (killed_ns - estimate_path.stat().st_mtime_ns) * 1e-9
    print(f"kill -9 loss: {loss_s:.3f} s at the kill, worst {worst_stale_s:.3f} s while "
          "running (wall time)")
    assert max(loss_s, worst_stale_s) < _KILL_LOSS_MAX_S
    health = read_health_csv(out / "health.csv")
    assert len(health) >= len(estimate)
    assert not (out / "metrics.json").exists()
