"""Run one fuzz target for a wall time, coverage-guided, and keep what it finds.

Hypothesis runs in batches until the time is spent; each example is traced (the lines of
berth, rosbags and PyYAML it runs, as arcs), and an input that reaches an arc no earlier
one did is kept in `tests/badinput/fuzz_corpus/<target>/` and mutated further by later
batches. A crash (anything but a one-line BerthError, or an example running longer than
`EXAMPLE_TIMEOUT_S`) is kept as `crash-*.json`, printed, and the run goes on.

    nice -n 19 python -m tests.badinput.fuzz_run --target bag --seconds 600
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import yaml
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from tests.badinput.fuzz import (
    CORPUS_DIR,
    ROOT,
    TARGETS,
    FuzzInput,
    load_corpus,
    mutated,
    run_target,
    save_input,
    strategy,
)

# One example taking longer than this is a hang, kept as a crash.
EXAMPLE_TIMEOUT_S = 20


# ---- coverage ---------------------------------------------------------------------------

class ArcTracer:
    """Collect (file, previous line, line) arcs run in the files under some folders."""

    def __init__(self, roots: tuple[str, ...]) -> None:
        self.roots = roots
        self.arcs: set[tuple[str, int, int]] = set()
        self._wanted: dict[str, bool] = {}

    def _trace_call(self, frame: FrameType, event: str, arg: object) -> Any:
        filename = frame.f_code.co_filename
        wanted = self._wanted.get(filename)
        if wanted is None:
            wanted = self._wanted[filename] = filename.startswith(self.roots)
        if not wanted:
            return None
        previous = -1
        arcs = self.arcs

        def trace_line(frame: FrameType, event: str, arg: object) -> Any:
            nonlocal previous
            if event == "line":
                arcs.add((filename, previous, frame.f_lineno))
                previous = frame.f_lineno
            return trace_line

        return trace_line

    def run(self, call: Callable[[], None]) -> set[tuple[str, int, int]]:
        """Run `call` traced; return the arcs it ran (its exception propagates)."""
        self.arcs = set()
        sys.settrace(self._trace_call)
        try:
            call()
        finally:
            sys.settrace(None)
        return self.arcs


def _trace_roots() -> tuple[str, ...]:
    import rosbags.rosbag1

    roots = [str(ROOT / pkg) + os.sep for pkg in ("slam", "tags", "tools", "control",
                                                   "planning")]
    roots.append(str(Path(rosbags.rosbag1.__file__).parents[1]) + os.sep)  # a namespace package
    roots.append(str(Path(yaml.__file__).parent) + os.sep)
    return tuple(roots)


# ---- the driver -------------------------------------------------------------------------

@dataclass
class FuzzReport:
    """What one timed run did."""

    target: str
    seconds: float = 0.0
    examples: int = 0
    arcs: int = 0
    kept: int = 0
    crashes: dict[str, str] = field(default_factory=dict)
    """Crash signature (type and innermost frame) -> the kept file."""


class _TimeoutError(Exception):
    pass


def _on_alarm(signum: int, frame: FrameType | None) -> None:
    raise _TimeoutError(f"one example ran longer than {EXAMPLE_TIMEOUT_S} s")


def _signature(err: BaseException) -> str:
    frames = traceback.extract_tb(err.__traceback__)
    where = f"{Path(frames[-1].filename).name}:{frames[-1].lineno}" if frames else "?"
    return f"{type(err).__name__} at {where}"


def fuzz(target: str, seconds: float, folder: Path = CORPUS_DIR, save: bool = True,
         batch: int = 200, trace: bool = True, grow: bool = True) -> FuzzReport:
    """Fuzz one target for `seconds` of wall time; keep new-coverage inputs and crashes.

    Args:
        target: a key of `TARGETS`.
        seconds: wall time, s (the batch in progress finishes).
        folder: the corpus folder (one sub-folder per target).
        save: keep inputs in `folder`; False only reports.
        batch: examples per Hypothesis run.
        trace: measure coverage (keep new-arc inputs).
        grow: also mutate kept inputs (False: fresh inputs only, for comparison).

    Returns:
        The report (examples run, arcs seen, inputs kept, crashes by signature).
    """
    report = FuzzReport(target)
    tracer = ArcTracer(_trace_roots())
    seen: set[tuple[str, int, int]] = set()
    kept = load_corpus(target, folder)
    for item in kept:  # the saved corpus is the starting coverage
        # An unfixed crasher raises here; the replay test reports it.
        with contextlib.suppress(Exception):
            seen |= tracer.run(lambda item=item: run_target(target, item))  # type: ignore[misc]
    start = time.monotonic()
    previous_alarm = signal.signal(signal.SIGALRM, _on_alarm)

    def one(item: FuzzInput) -> None:
        report.examples += 1
        signal.alarm(EXAMPLE_TIMEOUT_S)
        try:
            arcs = tracer.run(lambda: run_target(target, item)) if trace else set()
        except Exception as err:
            signal.alarm(0)
            signature = _signature(err)
            if signature not in report.crashes:
                path = save_input(target, item, "crash", folder) if save else None
                report.crashes[signature] = str(path)
                print(f"crash: {signature}: {err!r:.300}\n  input: {item.to_json()[:300]}",
                      file=sys.stderr, flush=True)
            return
        signal.alarm(0)
        if arcs - seen:
            seen.update(arcs)
            if save and save_input(target, item, "cov", folder) is not None:
                report.kept += 1
            kept.append(item)

    try:
        while time.monotonic() - start < seconds:
            fresh = strategy(target)
            grown = st.sampled_from(list(kept)).flatmap(mutated) if kept and grow else fresh
            inputs = st.one_of(fresh, grown)

            @settings(max_examples=batch, database=None, deadline=None, derandomize=False,
                      phases=[Phase.generate],
                      suppress_health_check=list(HealthCheck))
            @given(inputs)
            def run_batch(item: FuzzInput) -> None:
                if time.monotonic() - start < seconds:
                    one(item)

            run_batch()
    finally:
        signal.signal(signal.SIGALRM, previous_alarm)
    report.seconds = time.monotonic() - start
    report.arcs = len(seen)
    return report


def main(argv: list[str] | None = None) -> int:
    """Run the fuzz driver from the command line.

    Example:
        nice -n 19 python -m tests.badinput.fuzz_run --target bag --seconds 600
    """
    parser = argparse.ArgumentParser(
        prog="python -m tests.badinput.fuzz_run", description=main.__doc__,
        epilog="example: nice -n 19 python -m tests.badinput.fuzz_run --target tum --seconds 600",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--target", choices=sorted(TARGETS), required=True)
    parser.add_argument("--seconds", type=float, default=60.0, help="wall time (s)")
    parser.add_argument("--corpus", type=Path, default=CORPUS_DIR)
    parser.add_argument("--no-save", action="store_true", help="keep nothing")
    parser.add_argument("--no-trace", action="store_true",
                        help="no coverage: plain Hypothesis, for comparison")
    parser.add_argument("--no-grow", action="store_true",
                        help="measure coverage but never mutate kept inputs (comparison)")
    args = parser.parse_args(argv)
    # The readers' warnings (a recovered bag, a skipped message) are expected here.
    logging.disable(logging.WARNING)
    report = fuzz(args.target, args.seconds, args.corpus, save=not args.no_save,
                  trace=not args.no_trace, grow=not args.no_grow)
    print(json.dumps({**report.__dict__, "loadavg": os.getloadavg()}))
    return 1 if report.crashes else 0


if __name__ == "__main__":
    sys.exit(main())
