"""Closed-loop docking benchmark: the same benchmark starts with fg / ekf / pnp / truth.

    berth bench docking        (or python -m tools.bench.docking)

Benchmark seeds only (>= 1000; the controller and planner were tuned on seeds < 1000).
Every estimator runs on the *same* starts and drifts (`tools.docking.montecarlo`), so
the gap between an estimator and truth in the loop is the estimator's cost.
"""

from __future__ import annotations

import json
import os
import time
from typing import Any

BENCH_SEED = 1000
ESTIMATORS = ("truth", "fg", "ekf", "pnp")


def run(quick: bool = False, starts: int | None = None, jobs: int = 2,
        estimators: tuple[str, ...] = ESTIMATORS) -> dict[str, Any]:
    """Run the Monte Carlo for each estimator on the benchmark starts; return the tables."""
    from control.boat import load_boat
    from planning.world import default_dataset_dir, load_world
    from tools.docking.montecarlo import McConfig, run_monte_carlo, summarize

    dataset = default_dataset_dir()
    world = load_world(dataset / "world.yaml")
    boat = load_boat(dataset / "boat.yaml")
    # `berth bench all` runs 4 starts per estimator to stay within its budget (a 60 s fg run
    # costs ~25 s CPU); the 200-start table is `run(starts=200)`.
    count = starts or (2 if quick else 4)
    out: dict[str, Any] = {"seed": BENCH_SEED, "starts": count, "jobs": jobs, "results": {},
                           "loadavg_start": list(os.getloadavg())}
    for name in estimators:
        config = McConfig(starts=count, seed=BENCH_SEED, estimator=name, jobs=jobs)
        start = time.perf_counter()
        runs = run_monte_carlo(config, world, boat)
        summary = summarize(config, runs)
        summary["wall_s"] = time.perf_counter() - start
        summary.pop("failures")
        out["results"][name] = summary
    out["loadavg_end"] = list(os.getloadavg())
    return out


def _fmt(stats: dict[str, Any], key: str, scale: float = 1.0) -> str:
    value = stats.get(key)
    return "-" if value is None else f"{scale * value:.1f}"


def render(result: dict[str, Any]) -> str:
    """Return the markdown section of the benchmark."""
    lines = ["## Closed-loop docking (estimator in the loop, fast camera)", "",
             f"`berth bench docking` - {result['starts']} starts, benchmark seed "
             f"{result['seed']}, drift up to 0.1 m/s, motor model; load average "
             f"{result['loadavg_start'][0]:.1f}.", "",
             "| estimator | docked | rate | pos median / p95 (cm) | heading median (deg) | "
             "arrival median (m/s) | cross-track median (cm) | wall contacts | wall s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, s in result["results"].items():
        arrival = s["arrival_speed_mps"]["median"]
        lines.append(
            f"| {name} | {s['docked']}/{s['starts']} | {100 * s['success_rate']:.1f} % | "
            f"{_fmt(s['final_position_error_m'], 'median', 100)} / "
            f"{_fmt(s['final_position_error_m'], 'p95', 100)} | "
            f"{_fmt(s['final_heading_error_deg'], 'median')} | "
            f"{'-' if arrival is None else f'{arrival:.3f}'} | "
            f"{_fmt(s['cross_track_rmse_m'], 'median', 100)} | {s['wall_contacts']} | "
            f"{s['wall_s']:.0f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(json.dumps(run(quick=True)))
