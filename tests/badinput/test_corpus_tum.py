"""Bad TUM trajectories given to `berth evaluate`: one line naming the file, line and value.

Cases are made at test time from the embedded run's truth.tum (its first 400 poses):
too few columns, text, NaN, stamps going backwards, millisecond stamps, 1e300 values,
no time overlap with the other file, binary and latin-1 bytes. Each is tried as the
estimate and as the truth; `--json` output and the `--plot` file must not appear.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from tests.badinput.conftest import RUN_DIR, assert_one_error, run_berth

Rows = list[list[str]]


def _rows() -> Rows:
    lines = (RUN_DIR / "truth.tum").read_text().splitlines()
    return [line.split() for line in lines if line and not line.startswith("#")][:400]


def _text(rows: Rows) -> bytes:
    return ("# t x y z qx qy qz qw\n" + "".join(" ".join(r) + "\n" for r in rows)).encode()


def _edit_row(index: int, column: int, value: str) -> Callable[[Rows], bytes]:
    def apply(rows: Rows) -> bytes:
        rows[index][column] = value
        return _text(rows)
    return apply


def _swap(rows: Rows) -> bytes:
    rows[200], rows[201] = rows[201], rows[200]
    return _text(rows)


def _milliseconds(rows: Rows) -> bytes:
    for row in rows:
        row[0] = str(round(float(row[0]) * 1000))
    return _text(rows)


def _shift(seconds: float) -> Callable[[Rows], bytes]:
    def apply(rows: Rows) -> bytes:
        for row in rows:
            row[0] = f"{float(row[0]) + seconds:.9f}"
        return _text(rows)
    return apply


def _drop_column(rows: Rows) -> bytes:
    return _text([row[:7] for row in rows])


def _latin1(rows: Rows) -> bytes:
    return "# trajectoire du bateau, r\u00e9f\u00e9rence\n".encode("latin-1") + _text(rows)


def _one_pose(rows: Rows) -> bytes:
    return _text(rows[:1])


# (case id, file maker, needles besides the file name)
CASES: list[tuple[str, Callable[[Rows], bytes], tuple[str, ...]]] = [
    ("empty", lambda rows: b"", ("no poses",)),
    ("comments-only", lambda rows: b"# t x y z qx qy qz qw\n", ("no poses",)),
    ("seven-columns", _drop_column, ('line 2', '8 columns', 'got 7')),
    ("three-columns", lambda rows: _text([r[:3] for r in rows]), ('line 2', '8 columns', 'got 3')),
    ("nine-columns", lambda rows: _text([[*r, "1"] for r in rows]),
     ('line 2', '8 columns', 'got 9')),
    ("text-value", _edit_row(10, 2, "north"), ('line 12', "'north'")),
    ("text-stamp", _edit_row(0, 0, "yesterday"), ('line 2', "'yesterday'")),
    ("nan-position", _edit_row(5, 1, "nan"), ('line 7', 'x = nan')),
    ("inf-quaternion", _edit_row(5, 7, "inf"), ('line 7', 'qw = inf')),
    ("huge-position", _edit_row(7, 1, "1e300"), ('line 9', 'x = 1e300')),
    ("huge-quaternion", _edit_row(7, 4, "1e300"), ('line 9', '[1e300,')),
    ("zero-quaternion", lambda rows: _text([[*r[:4], "0", "0", "0", "0"] for r in rows]),
     ('line 2', 'quaternion [0, 0, 0, 0]')),
    ("stamps-backwards", _swap, ('line 203', 'stamp {stamp_200} s', 'line 202')),
    ("stamps-milliseconds", _milliseconds, ('line 2', 'stamp {stamp_0_ms}', 'milliseconds')),
    ("stamp-negative", _edit_row(0, 0, "-5.0"), ('line 2', 'stamp -5.0 s')),
    ("binary", lambda rows: bytes(range(256)) * 8, ('line 2', 'byte 0x80 at offset 128')),
    ("latin-1-comment", _latin1, ('line 1', 'byte 0xe9 at offset 26')),
]

NO_OVERLAP: list[tuple[str, Callable[[Rows], bytes], tuple[str, ...]]] = [
    ("an-hour-later", _shift(3600.0), ('overlap', '{stamp_0_late}..')),
    ("one-pose", _one_pose, ('at least 2 poses', 'got 1 pose')),
]


def _evaluate(estimate: Path, truth: Path, tmp_path: Path) -> tuple[list[str], Path]:
    plot = tmp_path / "ape.png"
    return ["evaluate", str(estimate), "--truth", str(truth), "--plot", str(plot)], plot


@pytest.mark.parametrize("role", ["estimate", "truth"])
@pytest.mark.parametrize(("make", "needles"),
                         [pytest.param(m, n, id=c) for c, m, n in CASES + NO_OVERLAP])
def test_evaluate_refuses_a_bad_trajectory(role: str, make: Callable[[Rows], bytes],
                                           needles: tuple[str, ...], tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "good.tum"
    good.write_bytes(_text(_rows()))
    bad = tmp_path / "bad.tum"
    bad.write_bytes(make(_rows()))
    estimate, truth = (bad, good) if role == "estimate" else (good, bad)
    # Values the cases put in the file: named by {placeholder}.
    rows = _rows()
    values = {"stamp_200": f"{float(rows[200][0]):.9f}",
              "stamp_0_ms": str(round(float(rows[0][0]) * 1000)),
              "stamp_0_late": f"{float(rows[0][0]) + 3600:.3f}"}
    needles = tuple(n.format(**values) if "{" in n else n for n in needles)
    argv, plot = _evaluate(estimate, truth, tmp_path)
    code, lines = run_berth([*argv, "--json"], capsys)
    assert_one_error(code, lines, str(bad), *needles)
    assert not plot.exists()
    assert good.read_bytes() == _text(_rows()), "the good input was changed"
