"""Gain tuning: Optuna proposes docking-controller gains, the sweep executors fly them.

A tune job is a docking job (its starts, drifts and estimator, drawn as `berth dock-mc`
draws them) plus a search space over DockGains fields. Every trial flies the same starts,
so trials differ only in their gains. Optuna's multi-objective TPE sampler (seeded)
proposes `batch` trials at a time; their runs are ordinary sweep items (the item function
both executors call, with `controller` and `gains` added), streamed into one results.jsonl.
A rerun asks the same seeded sampler the same questions, finds the items done and skips
them, so an interrupted tune resumes where it stopped.

Objectives: docking success rate (maximise) and the median final position error over all
runs (minimise). Two baseline rows fly the same starts: the thesis's path-following law
with its hand-tuned gains (K1, K2, K3) = (0.5, 20, 5), and the dock controller's defaults
(also the first trial, so the search starts from them). The Pareto front is computed over
trials and baselines together.

Job file (``kind: tune``)::

    kind: tune
    seed: 7                 # dock-mc --seed of the starts (< 1000: development)
    starts: 4               # per drift
    drifts_mps: [0.0, 0.05]
    estimator: truth
    duration_s: 60
    trials: 16
    batch: 4                # trials flown together
    sampler_seed: 0
    space:                  # DockGains field: [low, high]
      cruise_speed_mps: [0.08, 0.25]
      heading_wn_radps: [1.0, 4.0]
"""

from __future__ import annotations

import hashlib
import json
import math
import statistics
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from tools.sweep.executors import RESULTS, SweepError, read_results, run_sweep, start_ray
from tools.sweep.job import JobError, parse_job

__all__ = ["THESIS_GAINS", "TrialRow", "TuneJob", "TuneOutcome", "load_tune_job", "pareto",
           "parse_tune_job", "run_tune"]

THESIS_GAINS = (0.5, 20.0, 5.0)
"""The thesis's hand-tuned path-following gains (K1, K2, K3)."""

_DOCKING_KEYS = ("seed", "starts", "drifts_mps", "duration_s", "world", "boat")


@dataclass(frozen=True)
class TuneJob:
    """An expanded tune job: the shared starts (docking items) and the search."""

    starts: tuple[dict[str, Any], ...]
    space: dict[str, tuple[float, float]]
    trials: int
    batch: int
    sampler_seed: int
    estimator: str


@dataclass(frozen=True)
class TrialRow:
    """One row of the tuning table: a trial or a baseline, scored over the same starts."""

    name: str
    controller: str
    gains: dict[str, float] | tuple[float, ...]
    runs: int
    docked: int
    failed_items: int
    success_rate: float
    median_error_m: float
    median_time_s: float | None

    def as_json(self) -> dict[str, Any]:
        """Return the row as JSON-able values (inf/NaN as None)."""
        def clean(x: float | None) -> float | None:
            return None if x is None or not math.isfinite(x) else round(x, 5)

        gains = dict(self.gains) if isinstance(self.gains, dict) else list(self.gains)
        return {"name": self.name, "controller": self.controller, "gains": gains,
                "runs": self.runs, "docked": self.docked, "failed_items": self.failed_items,
                "success_rate": round(self.success_rate, 4),
                "median_error_m": clean(self.median_error_m),
                "median_time_s": clean(self.median_time_s)}


@dataclass
class TuneOutcome:
    """What a tune did: every row, the Pareto front's names, and the executor's totals."""

    rows: list[TrialRow] = field(default_factory=list)
    pareto: list[str] = field(default_factory=list)
    items: int = 0
    ran: int = 0
    skipped: int = 0
    wall_s: float = 0.0
    executor: str = "local"
    interrupted: bool = False


def load_tune_job(path: Path) -> TuneJob:
    """Return the tune job in a YAML file (relative world/boat paths beside it).

    Raises:
        JobError: unreadable file, unknown key, bad values.
    """
    from tags.yamlio import load_yaml

    try:
        data = load_yaml(path)
    except OSError as exc:
        raise JobError(f"cannot read the job {path}: {exc.strerror}") from exc
    if not isinstance(data, Mapping):
        raise JobError(f"{path}: expected a mapping with kind: tune")
    return parse_tune_job(data, path.parent, str(path))


def parse_tune_job(data: Mapping[str, Any], base_dir: Path, name: str = "job") -> TuneJob:
    """Return the tune job described by `data` (a parsed job file)."""
    from control.dockctl import DockGains

    if data.get("kind") != "tune":
        raise JobError(f"{name}: kind must be 'tune', got {data.get('kind')!r}")
    allowed = ("kind", "estimator", "trials", "batch", "sampler_seed", "space", *_DOCKING_KEYS)
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise JobError(f"{name}: unknown key(s) {', '.join(unknown)}; expected "
                       f"{', '.join(allowed)}")
    estimator = data.get("estimator", "truth")
    docking = {"kind": "docking", "estimators": [estimator],
               **{k: data[k] for k in _DOCKING_KEYS if k in data}}
    starts = parse_job(docking, base_dir, name).items
    counts = {}
    for key, default, low in (("trials", 16, 1), ("batch", 4, 1), ("sampler_seed", 0, 0)):
        value = data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise JobError(f"{name}: {key} must be a whole number >= {low}, got {value!r}")
        counts[key] = value
    space_data = data.get("space")
    if not isinstance(space_data, Mapping) or not space_data:
        raise JobError(f"{name}: space must map DockGains fields to [low, high]")
    known = {f.name for f in fields(DockGains)}
    space: dict[str, tuple[float, float]] = {}
    for gain, bounds in space_data.items():
        if gain not in known:
            raise JobError(f"{name}: space: {gain!r} is not a DockGains field "
                           f"({', '.join(sorted(known))})")
        if (not isinstance(bounds, list) or len(bounds) != 2
                or not all(isinstance(b, int | float) and not isinstance(b, bool)
                           and math.isfinite(b) for b in bounds)
                or not 0 < bounds[0] < bounds[1]):
            raise JobError(f"{name}: space: {gain} must be [low, high] with 0 < low < high, "
                           f"got {bounds!r}")
        space[str(gain)] = (float(bounds[0]), float(bounds[1]))
    return TuneJob(starts=tuple(starts), space=space, trials=counts["trials"],
                   batch=counts["batch"], sampler_seed=counts["sampler_seed"],
                   estimator=str(estimator))


def _label(gains: Mapping[str, float] | Sequence[float]) -> str:
    text = json.dumps(gains if isinstance(gains, Mapping) else list(gains), sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:8]


def _items(job: TuneJob, controller: str,
           gains: Mapping[str, float] | Sequence[float]) -> list[dict[str, Any]]:
    # Keyed by the gains, not the trial: a trial that repeats gains already flown (the
    # enqueued defaults, a resumed tune) finds its runs done.
    tag = f"tune/{controller}-{_label(gains)}"
    payload: Any = dict(gains) if isinstance(gains, Mapping) else list(gains)
    return [{**start, "key": tag + start["key"].removeprefix("dock/" + job.estimator),
             "controller": controller, "gains": payload} for start in job.starts]


def _row(name: str, controller: str, gains: Any, items: Sequence[dict[str, Any]],
         records: Mapping[str, dict[str, Any]]) -> TrialRow:
    results = [records[i["key"]]["result"] for i in items
               if records.get(i["key"], {}).get("status") == "done"]
    errors = [float(r["final_position_error_m"]) for r in results
              if r.get("final_position_error_m") is not None]
    times = [float(r["docked_at_s"]) for r in results
             if r.get("success") and r.get("docked_at_s") is not None]
    docked = sum(1 for r in results if r.get("success"))
    return TrialRow(name=name, controller=controller, gains=gains, runs=len(items),
                    docked=docked, failed_items=len(items) - len(results),
                    success_rate=docked / len(items),
                    median_error_m=statistics.median(errors) if errors else math.inf,
                    median_time_s=statistics.median(times) if times else None)


def pareto(rows: Sequence[TrialRow]) -> list[str]:
    """Return the names of the rows no other row beats on both success and error."""
    def beats(a: TrialRow, b: TrialRow) -> bool:
        return (a.success_rate >= b.success_rate and a.median_error_m <= b.median_error_m
                and (a.success_rate > b.success_rate or a.median_error_m < b.median_error_m))

    return [r.name for r in rows if not any(beats(o, r) for o in rows if o is not r)]


def run_tune(job: TuneJob, out_dir: Path, *, executor: str = "local", jobs: int = 1,
             address: str | None = None,
             progress: Callable[[int], None] | None = None) -> TuneOutcome:
    """Fly the baselines, then `job.trials` Optuna trials in batches; return every row.

    Raises:
        SweepError: Optuna (or Ray, for executor "ray") missing or unreachable.
    """
    try:
        import optuna
    except ImportError:
        raise SweepError("berth tune needs Optuna: pip install 'berth[tune]'") from None
    from control.dockctl import DockGains

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    outcome = TuneOutcome(executor=executor)
    ray_here = start_ray(address) if executor == "ray" else False
    try:
        def fly(batch: list[tuple[str, str, Any]]) -> list[TrialRow]:
            per_row = [_items(job, c, g) for _, c, g in batch]
            done = run_sweep([i for items in per_row for i in items], out_dir,
                             executor=executor, jobs=jobs, address=address, progress=progress)
            outcome.items += done.items
            outcome.ran += done.ran
            outcome.skipped += done.skipped
            outcome.wall_s += done.wall_s
            outcome.interrupted |= done.interrupted
            records = read_results(out_dir / RESULTS)
            return [_row(n, c, g, items, records)
                    for (n, c, g), items in zip(batch, per_row)]

        defaults = DockGains()
        default_gains = {k: float(getattr(defaults, k)) for k in job.space}
        outcome.rows += fly([("thesis", "path-following", THESIS_GAINS),
                             ("dock-defaults", "dock", default_gains)])
        sampler = optuna.samplers.TPESampler(seed=job.sampler_seed, constant_liar=True,
                                             n_startup_trials=max(job.batch, job.trials // 3))
        study = optuna.create_study(directions=["maximize", "minimize"], sampler=sampler)
        if all(lo <= default_gains[k] <= hi for k, (lo, hi) in job.space.items()):
            study.enqueue_trial(default_gains)
        number = 0
        while number < job.trials and not outcome.interrupted:
            asked = [study.ask() for _ in range(min(job.batch, job.trials - number))]
            batch = [(f"trial{t.number:03d}", "dock",
                      {k: t.suggest_float(k, lo, hi) for k, (lo, hi) in job.space.items()})
                     for t in asked]
            rows = fly(batch)
            for trial, row in zip(asked, rows):
                error = row.median_error_m if math.isfinite(row.median_error_m) else 10.0
                study.tell(trial, [row.success_rate, error])
            outcome.rows += rows
            number += len(asked)
    finally:
        if ray_here:
            import ray

            ray.shutdown()
    outcome.pareto = pareto(outcome.rows)
    return outcome
