"""Run sweep items on local processes or Ray; stream results to OUT/results.jsonl.

Both executors ship the same item dicts to the same function (`tools.sweep.items.run_item`
unless a caller passes another). Each finished item is appended to results.jsonl as one
JSON line and flushed at once, so an interrupted sweep keeps every finished result and a
rerun skips the items already done (items recorded as failed are tried again). An item
that raises is retried once, then recorded as failed with its error.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from tags.errors import BerthError
from tools.sweep.items import run_item

__all__ = ["EXECUTORS", "SweepError", "SweepOutcome", "read_results", "run_sweep", "start_ray"]

EXECUTORS = ("local", "ray")
RESULTS = "results.jsonl"
Runner = Callable[[dict[str, Any]], dict[str, Any]]


class SweepError(BerthError):
    """The sweep cannot run (missing Ray, unreachable cluster, bad options)."""


@dataclass(frozen=True)
class SweepOutcome:
    """What a sweep did: counts over all items (including those done by earlier runs)."""

    items: int
    done: int
    failed: int
    skipped: int
    ran: int
    wall_s: float
    executor: str
    interrupted: bool


def read_results(path: Path) -> dict[str, dict[str, Any]]:
    """Return the latest record per item key in a results.jsonl (a cut-off last line skipped)."""
    records: dict[str, dict[str, Any]] = {}
    if not path.exists():
        return records
    with path.open(encoding="utf-8") as stream:
        for line in stream:
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue  # the line being written when the sweep was killed
            if isinstance(record, dict) and "key" in record:
                records[str(record["key"])] = record
    return records


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


class _Recorder:
    """Append one JSON line per finished item; count outcomes; drive the progress bar."""

    def __init__(self, stream: IO[str], progress: Callable[[int], None] | None) -> None:
        self.stream = stream
        self.progress = progress
        self.done = 0
        self.failed = 0

    def write(self, record: dict[str, Any]) -> None:
        self.stream.write(json.dumps(record, default=str) + "\n")
        self.stream.flush()
        if record["status"] == "done":
            self.done += 1
        else:
            self.failed += 1
        if self.progress:
            self.progress(1)


def _done_record(item: dict[str, Any], result: dict[str, Any], attempts: int,
                 wall_s: float) -> dict[str, Any]:
    return {"key": item["key"], "status": "done", "attempts": attempts,
            "wall_s": round(wall_s, 3), "item": item, "result": result}


def _failed_record(item: dict[str, Any], error: str, attempts: int) -> dict[str, Any]:
    return {"key": item["key"], "status": "failed", "attempts": attempts, "item": item,
            "error": error}


def _timed(run: Runner, item: dict[str, Any]) -> tuple[dict[str, Any], float]:
    start = time.perf_counter()
    result = run(item)
    return result, time.perf_counter() - start


def run_sweep(items: Sequence[dict[str, Any]], out_dir: Path, *, executor: str = "local",
              jobs: int = 1, address: str | None = None, run: Runner = run_item,
              retries: int = 1, progress: Callable[[int], None] | None = None) -> SweepOutcome:
    """Run every item not already done in out_dir/results.jsonl; append each result.

    Args:
        items: the job's items (dicts with a unique `key`).
        out_dir: folder of results.jsonl (created).
        executor: "local" (processes; serial in this process when jobs == 1) or "ray".
        jobs: local worker processes.
        address: Ray cluster address; None starts a local Ray instance.
        run: the function that runs one item (picklable: a module-level function).
        retries: extra attempts for an item that raises.
        progress: called with 1 per finished item.

    Returns:
        Counts over all items, this run's and earlier runs'.

    Raises:
        SweepError: Ray missing or unreachable, unknown executor.
    """
    if executor not in EXECUTORS:
        raise SweepError(f"unknown executor {executor!r}; choose from {', '.join(EXECUTORS)}")
    start = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / RESULTS
    previous = read_results(path)
    finished = {key for key, rec in previous.items() if rec.get("status") == "done"}
    todo = [item for item in items if item["key"] not in finished]
    skipped = len(items) - len(todo)
    interrupted = False
    with path.open("a", encoding="utf-8") as stream:
        if path.stat().st_size and not path.read_bytes().endswith(b"\n"):
            stream.write("\n")  # end a line cut off by a kill, so the next one parses
        recorder = _Recorder(stream, progress)
        try:
            if executor == "ray":
                _run_ray(todo, run, retries, address, recorder)
            elif jobs <= 1:
                _run_serial(todo, run, retries, recorder)
            else:
                _run_pool(todo, run, retries, jobs, recorder)
        except KeyboardInterrupt:
            interrupted = True
    final = read_results(path)
    keys = {item["key"] for item in items}
    done = sum(1 for k in keys if final.get(k, {}).get("status") == "done")
    failed = sum(1 for k in keys if final.get(k, {}).get("status") == "failed")
    return SweepOutcome(items=len(items), done=done, failed=failed, skipped=skipped,
                        ran=recorder.done + recorder.failed,
                        wall_s=time.perf_counter() - start, executor=executor,
                        interrupted=interrupted)


def _run_serial(todo: Iterable[dict[str, Any]], run: Runner, retries: int,
                recorder: _Recorder) -> None:
    for item in todo:
        for attempt in range(1, retries + 2):
            try:
                result, wall_s = _timed(run, item)
            except Exception as exc:
                if attempt > retries:
                    recorder.write(_failed_record(item, _error_text(exc), attempt))
                continue
            recorder.write(_done_record(item, result, attempt, wall_s))
            break


def _run_pool(todo: Sequence[dict[str, Any]], run: Runner, retries: int, jobs: int,
              recorder: _Recorder) -> None:
    pool = ProcessPoolExecutor(jobs, initializer=_ignore_sigint)
    interrupted = False
    try:
        pending: dict[Future[tuple[dict[str, Any], float]], tuple[dict[str, Any], int]] = {
            pool.submit(_timed, run, item): (item, 1) for item in todo}
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                item, attempt = pending.pop(future)
                try:
                    result, wall_s = future.result()
                except Exception as exc:
                    # A raise in the item, or its worker dying (BrokenProcessPool): the
                    # pool cannot take a retry after a death, so that is recorded at once.
                    from concurrent.futures.process import BrokenProcessPool

                    if attempt <= retries and not isinstance(exc, BrokenProcessPool):
                        pending[pool.submit(_timed, run, item)] = (item, attempt + 1)
                    else:
                        recorder.write(_failed_record(item, _error_text(exc), attempt))
                    continue
                recorder.write(_done_record(item, result, attempt, wall_s))
    except KeyboardInterrupt:
        interrupted = True
        # Items in flight are dropped (a rerun does them); waiting for them could take
        # minutes. ProcessPoolExecutor has no public terminate before Python 3.14.
        for process in list(getattr(pool, "_processes", {}).values()):
            process.terminate()
        raise
    finally:
        pool.shutdown(wait=not interrupted, cancel_futures=True)


def _ignore_sigint() -> None:
    # Ctrl-C reaches the whole process group: only the parent should act on it, or a
    # worker's KeyboardInterrupt would come back as the item's error and be retried.
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def start_ray(address: str | None) -> bool:
    """Connect to Ray (a new local instance when `address` is None) unless already up.

    Returns:
        Whether this call started it (the caller then shuts it down).

    Raises:
        SweepError: Ray not installed, or unreachable.
    """
    try:
        import ray
    except ImportError:
        raise SweepError("--executor ray needs Ray: pip install 'berth[cluster]'") from None
    if ray.is_initialized():
        return False
    try:
        ray.init(address=address, log_to_driver=False, include_dashboard=False,
                 logging_level=logging.WARNING)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise SweepError(f"cannot reach Ray at {address or 'a new local instance'}: "
                         f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
                         ) from None
    return True


def _run_ray(todo: Sequence[dict[str, Any]], run: Runner, retries: int, address: str | None,
             recorder: _Recorder) -> None:
    started_here = start_ray(address)
    import ray

    # Ray itself retries a task whose worker died (max_retries); a raise inside the item
    # is retried here, as the local executor does, so both count attempts alike.
    remote = ray.remote(max_retries=1, retry_exceptions=False)(_timed)
    try:
        pending = {remote.remote(run, item): (item, 1) for item in todo}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                item, attempt = pending.pop(ref)
                try:
                    result, wall_s = ray.get(ref)
                except Exception as exc:
                    cause = getattr(exc, "cause", None) or exc
                    if attempt <= retries:
                        pending[remote.remote(run, item)] = (item, attempt + 1)
                    else:
                        recorder.write(_failed_record(item, _error_text(cause), attempt))
                    continue
                recorder.write(_done_record(item, result, attempt, wall_s))
    finally:
        if started_here:
            ray.shutdown()

