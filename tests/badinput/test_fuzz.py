"""Fuzz the readers of user files: only berth's one-line errors may escape.

Targets and inputs live in `tests/badinput/fuzz.py` (the TUM reader, the YAML loaders, the
image decoders, the bag reader). The default run replays every kept input of
`tests/badinput/fuzz_corpus/` (what earlier long runs found reaching new code, and the
crashers found, fixed and kept as regressions) and runs a short deterministic fuzz of
each target. `BERTH_FUZZ_SECONDS=600 pytest -m slow tests/badinput/test_fuzz.py` runs each
target that long, coverage-guided; `python -m tests.badinput.fuzz_run --target bag --seconds
600` does the same and adds what it finds to the corpus.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, given, settings

from tests.badinput.fuzz import (
    CORPUS_DIR,
    TARGETS,
    FuzzInput,
    corpus_files,
    replay,
    run_target,
    strategy,
)
from tests.badinput.fuzz_run import fuzz

QUICK = settings(max_examples=40, derandomize=True, database=None, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow])
# The bag reader is the slow one (a 216 kB bag per example).
QUICK_EXAMPLES = {"tum": 80, "yaml": 30, "image": 40, "bag": 12}


@pytest.mark.parametrize("target", sorted(TARGETS))
def test_the_saved_corpus_replays_through_its_target(target: str) -> None:
    crashes = []
    for path, item in replay(target):
        try:
            run_target(target, item)
        except Exception as err:
            crashes.append(f"{path.name}: {type(err).__name__}: {err}"[:300])
    assert not crashes, crashes


def test_the_saved_corpus_is_there_and_small() -> None:
    sizes = {t: sum(p.stat().st_size for p in corpus_files(t)) for t in TARGETS}
    counts = {t: len(corpus_files(t)) for t in TARGETS}
    assert all(count >= 3 for count in counts.values()), counts
    assert sum(sizes.values()) < 300_000, sizes
    assert not list(CORPUS_DIR.rglob("*.bag")) and not list(CORPUS_DIR.rglob("*.jpg"))


def test_a_kept_input_round_trips_through_json() -> None:
    item = FuzzInput("bag", 1000, ((3, 255), (999, 0)), b"\x00tail", "")
    assert FuzzInput.from_json(item.to_json()) == item
    assert len(item.materialize()) == 1005 and item.materialize()[3] == 255


def _quick(target: str) -> None:
    @settings(QUICK, max_examples=QUICK_EXAMPLES[target])
    @given(strategy(target))
    def run(item: FuzzInput) -> None:
        run_target(target, item)

    run()


@pytest.mark.parametrize("target", sorted(TARGETS))
def test_a_short_fuzz_raises_only_berth_errors(target: str) -> None:
    _quick(target)


@pytest.mark.slow
@pytest.mark.parametrize("target", sorted(TARGETS))
def test_a_long_coverage_guided_fuzz_finds_no_crash(target: str) -> None:
    seconds = float(os.environ.get("BERTH_FUZZ_SECONDS", "30"))
    report = fuzz(target, seconds, save=False)
    assert report.examples > 0 and not report.crashes, report
