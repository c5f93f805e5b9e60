"""Output paths are checked before any work, and a closed stdout reader ends berth quietly."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.badinput.conftest import RUN_DIR, assert_one_error, run_berth, short_bag


@pytest.fixture
def bag(tmp_path: Path) -> Path:
    return short_bag(tmp_path / "clip.bag", duration_s=0.5)


def test_replay_into_the_runs_own_folder_is_refused_and_its_truth_kept(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    run.mkdir()
    short_bag(run / "run.bag", duration_s=0.5)
    shutil.copy(RUN_DIR / "truth.tum", run / "truth.tum")
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    code, lines = run_berth(["replay", str(run / "run.bag"), "--out", str(run)], capsys)
    assert_one_error(code, lines, f"--out {run}", "folder of the input", "run.bag")
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before


def test_replay_out_that_is_an_existing_file_is_refused_and_the_file_kept(
        bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "notes.txt"
    target.write_text("keep me\n")
    code, lines = run_berth(["replay", str(bag), "--out", str(target)], capsys)
    assert_one_error(code, lines, str(target), "existing file")
    assert target.read_text() == "keep me\n"


def test_an_out_below_a_file_is_refused(
        bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "notes.txt"
    target.write_text("keep me\n")
    code, lines = run_berth(["replay", str(bag), "--out", str(target / "sub")], capsys)
    assert_one_error(code, lines, str(target / "sub"), "not a folder")
    assert target.read_text() == "keep me\n"


def test_an_unwritable_out_folder_is_refused_before_work(
        bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # /proc refuses new files even to root, for whom permission bits mean nothing.
    code, lines = run_berth(["replay", str(bag), "--out", "/proc/berth-out"], capsys)
    assert_one_error(code, lines, "/proc/berth-out", "not writable")


@pytest.mark.parametrize("verb", ["map", "calibrate"])
def test_a_folder_where_a_file_is_expected_is_refused(
        verb: str, bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "already"
    folder.mkdir()
    argv = {"map": ["map", str(bag), "--anchor-tags", "1", "--out", str(folder)],
            "calibrate": ["calibrate", str(bag), "--board", "9x6", "--square", "0.025",
                          "--out", str(folder)]}[verb]
    code, lines = run_berth(argv, capsys)
    assert_one_error(code, lines, str(folder), "is a folder, expected a file")
    assert list(folder.iterdir()) == []


def test_map_out_onto_its_own_bag_is_refused(
        bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # (--out onto the --world file is allowed: the survey updates it in place, atomically,
    # which is the `berth import tagslam` -> `berth map` workflow.)
    before = bag.read_bytes()
    code, lines = run_berth(["map", str(bag), "--anchor-tags", "1", "--out", str(bag)], capsys)
    assert_one_error(code, lines, str(bag), "is the input")
    assert bag.read_bytes() == before


def test_a_closed_stdout_reader_ends_berth_quietly() -> None:
    env = {**os.environ, "PYTHONPATH": str(RUN_DIR.parents[1])}
    truth = str(RUN_DIR / "truth.tum")
    process = subprocess.Popen(
        [sys.executable, "-m", "tools.cli.main", "evaluate", truth, "--truth", truth, "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    assert process.stdout is not None and process.stderr is not None
    # The reader goes away before berth writes (`| head -0`): every write meets EPIPE.
    process.stdout.close()
    stderr = process.stderr.read().decode()
    code = process.wait(timeout=120)
    assert stderr == ""
    assert code == 141


def test_dock_mc_out_that_is_an_existing_file_is_refused_before_any_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "notes.txt"
    target.write_text("keep me\n")
    code, lines = run_berth(["dock-mc", "--starts", "1", "--estimator", "truth",
                             "--out", str(target)], capsys)
    assert_one_error(code, lines, str(target), "existing file")
    assert target.read_text() == "keep me\n"


@pytest.mark.parametrize("flag,value", [("--max-drift", "nan"), ("--max-drift", "-0.1"),
                                        ("--duration", "inf"), ("--duration", "0")])
def test_dock_mc_refuses_bad_numbers(flag: str, value: str, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "mc"
    code, lines = run_berth(["dock-mc", "--starts", "1", "--estimator", "truth", flag, value,
                             "--out", str(out)], capsys)
    assert_one_error(code, lines, flag, value)
    assert not out.exists()
