"""Bad command-line numbers: NaN, inf, negative, zero and absurdly large values.

Every duration, size, rate, gate and count of every verb is tried with the values that
make no sense for it. Each must exit 1 with one `berth: error:` line naming the flag and
the value, before the verb does any work or creates its output.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.badinput.conftest import RUN_DIR, assert_one_error, run_berth

BAG = str(RUN_DIR / "run.bag")
TUM = str(RUN_DIR / "truth.tum")

# Bad values per kind of option. Positive quantities refuse 0; gates and offsets may be 0.
POSITIVE = ("nan", "inf", "-1", "0", "1e300")
NON_NEGATIVE = ("nan", "-inf", "-0.5", "1e300")
FINITE = ("nan", "inf", "1e300")
COUNT = ("0", "-1", "2.5", "nan", "1e300")

# (verb argv with {out} for its output, flag, bad values)
OPTIONS: list[tuple[list[str], str, tuple[str, ...]]] = [
    (["replay", BAG, "--out", "{out}"], "--max-duration", POSITIVE),
    (["replay", BAG, "--out", "{out}"], "--fuse-truth-segments", POSITIVE),
    (["replay", BAG, "--out", "{out}"], "--corner-offset", NON_NEGATIVE),
    (["evaluate", TUM, "--truth", TUM, "--plot", "{out}"], "--t-max-diff", NON_NEGATIVE),
    (["evaluate", TUM, "--truth", TUM, "--plot", "{out}"], "--max-gap", NON_NEGATIVE),
    (["evaluate", TUM, "--truth", TUM, "--plot", "{out}"], "--t-offset-search", NON_NEGATIVE),
    (["detect", BAG, "--draw", "{out}"], "--size", POSITIVE),
    (["map", BAG, "--anchor-tags", "0", "--out", "{out}"], "--tag-size", POSITIVE),
    (["map", BAG, "--anchor-tags", "0", "--out", "{out}"], "--corner-offset", NON_NEGATIVE),
    (["map", BAG, "--anchor-tags", "0", "--out", "{out}"], "--max-frames", COUNT),
    (["calibrate", TUM, "--board", "9x6", "--out", "{out}"], "--square", POSITIVE),
    (["calibrate", TUM, "--board", "9x6", "--square", "0.02", "--out", "{out}"],
     "--max-view-rms", POSITIVE),
    (["extrinsics", BAG, "--out", "{out}"], "--max-duration", POSITIVE),
    (["extrinsics", BAG, "--out", "{out}"], "--search", NON_NEGATIVE),
    (["extrinsics", BAG, "--out", "{out}"], "--every", COUNT),
    (["sim", "--out", "{out}"], "--duration", POSITIVE),
    (["sim", "--out", "{out}"], "--fps", POSITIVE),
    (["sim", "--out", "{out}"], "--jpeg-quality", (*COUNT, "101")),
    (["sim", "--out", "{out}"], "--workers", COUNT),
    (["sim", "--out", "{out}"], "--seed", ("-1", "2.5", "nan")),
    (["dock-sim", "--start", "1.5,0,3.14", "--out", "{out}"], "--duration", POSITIVE),
    (["dock-sim", "--start", "1.5,0,3.14", "--out", "{out}"], "--rate", POSITIVE),
    (["dock-sim", "--start", "1.5,0,3.14", "--out", "{out}"], "--wind", NON_NEGATIVE),
    (["dock-sim", "--start", "1.5,0,3.14", "--out", "{out}"], "--wind-dir", FINITE),
    (["dock-mc", "--out", "{out}"], "--duration", POSITIVE),
    (["dock-mc", "--out", "{out}"], "--max-drift", NON_NEGATIVE),
    (["dock-mc", "--out", "{out}"], "--starts", COUNT),
    (["dock-mc", "--out", "{out}"], "--jobs", COUNT),
    (["live", "--out", "{out}"], "--imu-rate", POSITIVE),
    (["live", "--out", "{out}"], "--segment-s", POSITIVE),
    (["live", "--out", "{out}"], "--max-record-mb", POSITIVE),
    (["live", "--out", "{out}"], "--watchdog-scale", POSITIVE),
    (["live", "--out", "{out}"], "--max-duration", POSITIVE),
    (["live", "--out", "{out}"], "--frame-every", COUNT),
    (["vehicle-sim", "--truth", "{out}"], "--camera-rate", POSITIVE),
    (["vehicle-sim", "--truth", "{out}"], "--noise-px", NON_NEGATIVE),
    (["vehicle-sim", "--truth", "{out}"], "--clock-drift-ppm", FINITE),
    (["vehicle-sim", "--truth", "{out}"], "--max-duration", POSITIVE),
    (["sysid", "{out}", "--excite"], "--segment", POSITIVE),
    (["sysid", "{out}", "--excite"], "--pose-sigma", POSITIVE),
    (["sysid", "{out}", "--excite"], "--heading-sigma", POSITIVE),
    (["sysid", "{out}", "--excite"], "--duration", POSITIVE),
    (["sysid", "{out}", "--excite"], "--excite-rate", POSITIVE),
    (["sysid", "{out}", "--excite"], "--pose-rate", POSITIVE),
]

CASES = [pytest.param(argv, flag, value, id=f"{argv[0]}{flag}={value}")
         for argv, flag, values in OPTIONS for value in values]


@pytest.mark.parametrize(("argv", "flag", "value"), CASES)
def test_a_bad_number_is_refused_before_any_work(argv: list[str], flag: str, value: str,
                                                 tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    full = [str(out) if part == "{out}" else part for part in argv] + [f"{flag}={value}"]
    code, lines = run_berth(full, capsys)
    line = assert_one_error(code, lines, flag, value)
    assert_names_value(line, value)
    assert not out.exists(), f"{out} was created"


def assert_names_value(line: str, value: str) -> None:
    """Assert the message ends by quoting the bad value (`got 0`, `got '2.5'`), not a bound."""
    assert re.search(rf"got '?{re.escape(value)}'?$", line), (value, line)


# Usage errors argparse finds itself: a missing argument, a bad choice, a malformed value.
USAGE: list[tuple[list[str], tuple[str, ...]]] = [
    (["replay"], ("replay", "required", "BAG")),
    (["replay", BAG, "--estimator", "kalman", "--out", "{out}"], ("estimator kalman",)),
    (["replay", BAG, "--mode", "sideways", "--out", "{out}"], ("--mode", "'sideways'")),
    (["replay", BAG, "--topic", "imu", "--out", "{out}"], ("--topic", "KIND=/topic", "got 'imu'")),
    (["evaluate", TUM], ("evaluate", "--truth")),
    (["evaluate", TUM, "--truth", TUM, "--align", "se4", "--plot", "{out}"], ("--align", "'se4'")),
    (["evaluate", TUM, "--truth", TUM, "--rpe-delta", "2.5", "--plot", "{out}"],
     ("--rpe-delta", "whole number", "got '2.5'")),
    (["evaluate", TUM, "--truth", TUM, "--rpe-delta", "-3m", "--plot", "{out}"],
     ("--rpe-delta",)),
    (["evaluate", TUM, "--truth", TUM, "--segments", "10,-5", "--plot", "{out}"],
     ("--segments", "'-5'")),
    (["evaluate", TUM, "--truth", TUM, "--exclude", "5:1", "--plot", "{out}"],
     ("--exclude", "END", "got '5:1'")),
    (["evaluate", TUM, "--truth", TUM, "--tf-frames", "map", "--plot", "{out}"],
     ("--tf-frames", "PARENT,CHILD", "got 'map'")),
    (["evaluate", TUM, "--truth", TUM, "--t-offset", "soon", "--plot", "{out}"],
     ("--t-offset", "auto", "got 'soon'")),
    (["plan", "--start", "1.0,2.0", "--out", "{out}"], ("--start", "3 numbers", "'1.0,2.0'")),
    (["plan", "--start", "nan,0,0", "--out", "{out}"], ("--start", "got 'nan,0,0'")),
    (["dock-sim", "--start", "1,0,0", "--planner", "astar", "--out", "{out}"],
     ("--planner", "'astar'")),
    (["sim", "--resolution", "1280by720", "--out", "{out}"],
     ("resolution", "WxH", "got '1280by720'")),
    (["sim", "--resolution", "0x720", "--out", "{out}"], ("resolution 0x720",)),
    (["sim", "--start", "1,2", "--out", "{out}"], ("start", "3 finite numbers", "got '1,2'")),
    (["calibrate", TUM, "--board", "9by6", "--square", "0.02", "--out", "{out}"],
     ("--board", "got '9by6'")),
    (["calibrate", TUM, "--board", "0x6", "--square", "0.02", "--out", "{out}"],
     ("--board", "got 0x6")),
    (["bag"], ("bag", "COMMAND")),
    (["bag", "mend", BAG, "{out}"], ("COMMAND", "'mend'")),
    (["map", BAG, "--out", "{out}"], ("--anchor-tags",)),
    (["map", BAG, "--anchor-tags", "zero", "--out", "{out}"], ("--anchor-tags", "'zero'")),
]


@pytest.mark.parametrize(("argv", "needles"),
                         [pytest.param(a, n, id=" ".join([*a[:1], n[0]])) for a, n in USAGE])
def test_a_usage_error_is_one_line(argv: list[str], needles: tuple[str, ...], tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    full = [str(out) if part == "{out}" else part for part in argv]
    code, lines = run_berth(full, capsys)
    assert_one_error(code, lines, *needles)
    assert not out.exists(), f"{out} was created"


# The in-process runs above are faithful only if the installed command behaves the same:
# a sample through a real process (stderr, exit code, nothing written).
SAMPLE = [CASES[0], CASES[37], CASES[120], CASES[-1]]


@pytest.mark.parametrize(("argv", "flag", "value"), SAMPLE)
def test_the_berth_process_prints_the_same_one_line(argv: list[str], flag: str, value: str,
                                                    tmp_path: Path) -> None:
    out = tmp_path / "out"
    full = [str(out) if part == "{out}" else part for part in argv] + [f"{flag}={value}"]
    done = subprocess.run([sys.executable, "-m", "tools.cli.main", *full], capture_output=True,
                          text=True, timeout=120, cwd=RUN_DIR.parents[1])
    assert_names_value(assert_one_error(done.returncode, done.stderr.splitlines(), flag, value),
                       value)
    assert done.stdout == "" and not out.exists()
