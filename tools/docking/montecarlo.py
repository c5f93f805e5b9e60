"""Monte Carlo over closed-loop docking runs: starts, disturbances, parallel runs, summary.

Starts are uniform over the pool's free space: x, y uniform in the pool, heading uniform,
rejected when the hull (boat.yaml length x beam, with `start_margin_m`) would touch a
wall or the dock, or when base_link is already within 0.3 m of the dock point. That
includes the thesis's APF failure region beside the dock (x ~ 0, |y| ~ 2.5). Each run
draws a steady drift (speed uniform in [0, max_drift_mps], direction uniform) and its own
seed; run i of a Monte Carlo with seed S uses seed S * 100003 + i for everything it draws,
so a run's result does not depend on which process ran it or in which order (parallel =
serial, checked by a test).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from control.boat import BoatConfig
from control.contact import find_contacts, walls_from_world
from planning.world import WorldConfig

__all__ = ["McConfig", "RunSpec", "hold_bound", "passive_drift_limit_mps", "run_monte_carlo",
           "sample_runs", "summarize"]

SEED_STRIDE = 100003
DOCK_HEADING_RAD = math.pi
"""The docked heading (tools.docking.loop's success test: bow into the berth, along -x)."""


@dataclass(frozen=True)
class RunSpec:
    """One Monte Carlo run: start, drift and seed."""

    index: int
    start: tuple[float, float, float]
    current_mps: tuple[float, float]
    seed: int


@dataclass(frozen=True)
class McConfig:
    """Settings of a Monte Carlo.

    Attributes:
        starts: number of runs.
        seed: the Monte Carlo's seed (development < 1000, benchmark >= 1000).
        estimator: "truth", "fg", "ekf" or "pnp".
        max_drift_mps: largest steady drift, m/s.
        duration_s: longest run, s.
        start_margin_m: hull clearance required at a start, m.
        jobs: worker processes (1: serial, in this process).
    """

    starts: int = 20
    seed: int = 0
    estimator: str = "fg"
    max_drift_mps: float = 0.1
    duration_s: float = 90.0
    start_margin_m: float = 0.03
    jobs: int = 1


def sample_runs(config: McConfig, world: WorldConfig, boat: BoatConfig) -> list[RunSpec]:
    """Return the Monte Carlo's runs (deterministic in the seed)."""
    rng = np.random.default_rng(config.seed)
    walls = walls_from_world(world)
    pool = world.pool
    out: list[RunSpec] = []
    while len(out) < config.starts:
        x = float(rng.uniform(pool.x_min_m, pool.x_max_m))
        y = float(rng.uniform(pool.y_min_m, pool.y_max_m))
        heading = float(rng.uniform(-math.pi, math.pi))
        speed = float(rng.uniform(0.0, config.max_drift_mps))
        direction = float(rng.uniform(-math.pi, math.pi))
        margin = 2 * config.start_margin_m
        if find_contacts(x, y, heading, boat.length_m + margin, boat.beam_m + margin, walls):
            continue
        if math.hypot(x, y) < 0.3 or x < 0.0:
            continue
        index = len(out)
        out.append(RunSpec(index, (x, y, heading),
                           (speed * math.cos(direction), speed * math.sin(direction)),
                           config.seed * SEED_STRIDE + index))
    return out


_WORKER: dict[str, Any] = {}


def _init_worker(world: WorldConfig, boat: BoatConfig, estimator: str, duration_s: float) -> None:
    _WORKER.update(world=world, boat=boat, estimator=estimator, duration_s=duration_s)


def _run_one(spec: RunSpec) -> dict[str, Any]:
    from tools.docking.loop import LoopConfig, run_loop

    config = LoopConfig(spec.start, estimator=_WORKER["estimator"],
                        current_mps=spec.current_mps, duration_s=_WORKER["duration_s"],
                        seed=spec.seed)
    cpu_start = time.process_time()
    try:
        result = run_loop(config, _WORKER["world"], _WORKER["boat"])
    except Exception as exc:
        return {"index": spec.index, "start": list(spec.start), "success": False,
                "failure_cause": f"error: {type(exc).__name__}: {exc}", "seed": spec.seed,
                "current_mps": list(spec.current_mps), "docked": False}
    metrics = dict(result.metrics)
    metrics["index"] = spec.index
    metrics["cpu_s"] = time.process_time() - cpu_start
    return metrics


def run_monte_carlo(config: McConfig, world: WorldConfig, boat: BoatConfig,
                    progress: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    """Run every sampled start and return the per-run metrics in run order."""
    specs = sample_runs(config, world, boat)
    init = (world, boat, config.estimator, config.duration_s)
    results: list[dict[str, Any]] = []
    if config.jobs <= 1:
        _init_worker(*init)
        for spec in specs:
            results.append(_run_one(spec))
            if progress:
                progress(1)
    else:
        with ProcessPoolExecutor(config.jobs, initializer=_init_worker, initargs=init) as pool:
            for metrics in pool.map(_run_one, specs):
                results.append(metrics)
                if progress:
                    progress(1)
    return sorted(results, key=lambda m: int(m["index"]))


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"median": None, "p95": None, "max": None}
    data = np.asarray(values, dtype=float)
    return {"median": float(np.median(data)), "p95": float(np.percentile(data, 95)),
            "max": float(np.max(data))}


def summarize(config: McConfig, runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Return the Monte Carlo's JSON summary (the keys `berth dock-mc --json` prints)."""
    ok = [r for r in runs if r.get("success")]

    def column(key: str) -> list[float]:
        return [float(r[key]) for r in ok if r.get(key) is not None]

    return {
        "starts": len(runs),
        "docked": len(ok),
        "success_rate": len(ok) / len(runs) if runs else 0.0,
        "final_position_error_m": _stats(column("final_position_error_m")),
        "final_heading_error_deg": _stats(column("final_heading_error_deg")),
        "arrival_speed_mps": _stats(column("arrival_speed_mps")),
        "cross_track_rmse_m": _stats(column("cross_track_rmse_m")),
        "time_to_dock_s": _stats(column("docked_at_s")),
        "wall_contacts": sum(1 for r in runs if r.get("wall_contact_steps", 0)),
        "seeds": {"monte_carlo": config.seed, "runs": [int(r["seed"]) for r in runs]},
        "failures": [{"start": r["start"], "cause": r.get("failure_cause")}
                     for r in runs if not r.get("success")],
        "estimator": config.estimator,
        "max_drift_mps": config.max_drift_mps,
        "causes": _causes(runs),
        "by_lateral_drift": _by_lateral_drift(runs),
    }


LATERAL_DRIFT_BINS_MPS = (0.0, 0.01, 0.03, math.inf)
"""Edges of the drift-across-the-dock-axis bins of `by_lateral_drift`, m/s."""


def _by_lateral_drift(runs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Return success counts binned by the drift's component across the dock axis.

    The berth is a 0.4 m slot for a 0.26 m hull (7 cm each side) and a resting hull has
    no lateral force but the flow on it: drift across the axis presses a docked boat
    against a finger, which no heading within the 5 deg tolerance can prevent. The bins
    show how much of the failure rate that physics explains.
    """
    out = []
    for lo, hi in itertools.pairwise(LATERAL_DRIFT_BINS_MPS):
        inside = [r for r in runs if lo <= abs(float(r.get("current_mps", [0.0, 0.0])[1])) < hi]
        out.append({"lateral_drift_mps": [lo, None if math.isinf(hi) else hi],
                    "starts": len(inside), "docked": sum(1 for r in inside if r.get("success"))})
    return out


def _causes(runs: Sequence[dict[str, Any]]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for r in runs:
        if not r.get("success"):
            key = str(r.get("failure_cause")).split(" at ")[0]
            counts[key] = counts.get(key, 0) + 1
    return counts


def with_estimator(config: McConfig, estimator: str) -> McConfig:
    """Return the same Monte Carlo with another estimator in the loop (same starts)."""
    return replace(config, estimator=estimator)


def passive_drift_limit_mps(boat: BoatConfig, position_tol_m: float = 0.05,
                            hold_s: float = 10.0) -> float:
    """Return the normal current a hull left to drift crosses the tolerance in `hold_s`.

    From rest at one edge, m v' = D2 (c - v)^2 gives y(t) = (m / D2) ln cosh(t / tau) with
    tau = m / (D2 c): crossing 2 tol in hold_s needs c <= (m / D2) acosh(e^(2 tol D2 / m)) / T.
    """
    m, d2 = boat.mass_kg, boat.drag[1]
    return m / d2 * math.acosh(math.exp(2 * position_tol_m * d2 / m)) / hold_s


def hold_bound(runs: Sequence[dict[str, Any]], boat: BoatConfig) -> dict[str, Any]:
    """Return how many runs a perfect controller could hold, per lateral-drift bin.

    `dynamic`: `control.hold.holdable` (weathervane within the heading tolerance, then a
    bang-bang dynamic hold: an estimate of the thrusters' limit, see `hold_limit`);
    `static`: weathervane, then the 10 s passive drift across the position tolerance
    (`passive_drift_limit_mps`), what a controller without a dynamic hold can reach.
    """
    from control.hold import hold_limit, holdable

    limit = hold_limit(boat)
    passive = replace(limit, lateral_current_mps=passive_drift_limit_mps(boat))
    bins: list[dict[str, Any]] = []
    for lo, hi in itertools.pairwise(LATERAL_DRIFT_BINS_MPS):
        inside = [r for r in runs if lo <= abs(float(r["current_mps"][1])) < hi]
        currents = [(float(r["current_mps"][0]), float(r["current_mps"][1])) for r in inside]
        bins.append({"lateral_drift_mps": [lo, None if math.isinf(hi) else hi],
                     "starts": len(inside),
                     "docked": sum(1 for r in inside if r.get("success")),
                     "dynamic": sum(holdable(c, limit, DOCK_HEADING_RAD) for c in currents),
                     "static": sum(holdable(c, passive, DOCK_HEADING_RAD) for c in currents)})
    total = max(1, len(runs))
    return {"bins": bins,
            "dynamic_rate": sum(int(b["dynamic"]) for b in bins) / total,
            "static_rate": sum(int(b["static"]) for b in bins) / total,
            "dynamic_limit_mps": limit.lateral_current_mps,
            "static_limit_mps": passive.lateral_current_mps,
            "dynamic_period_s": limit.period_s}
