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


DRIFTS_MPS = (0.0, 0.1)


def run(quick: bool = False, starts: int | None = None, jobs: int = 2,
        estimators: tuple[str, ...] = ESTIMATORS,
        drifts_mps: tuple[float, ...] = DRIFTS_MPS) -> dict[str, Any]:
    """Run the Monte Carlo per drift level and estimator on the benchmark starts."""
    from control.boat import load_boat
    from planning.world import default_dataset_dir, load_world
    from tools.docking.montecarlo import McConfig, hold_bound, run_monte_carlo, summarize

    dataset = default_dataset_dir()
    world = load_world(dataset / "world.yaml")
    boat = load_boat(dataset / "boat.yaml")
    # `berth bench all` runs 8 starts per estimator and drift to stay within its budget
    # (a 60 s fg run costs ~25 s CPU); the 200-start table is `run(starts=200)`.
    count = starts or (2 if quick else 8)
    out: dict[str, Any] = {"seed": BENCH_SEED, "starts": count, "jobs": jobs, "tables": [],
                           "controller": "dock", "loadavg_start": list(os.getloadavg())}
    for drift in drifts_mps:
        table: dict[str, Any] = {"max_drift_mps": drift, "results": {}}
        for name in estimators:
            config = McConfig(starts=count, seed=BENCH_SEED, estimator=name, jobs=jobs,
                              max_drift_mps=drift)
            start = time.perf_counter()
            runs = run_monte_carlo(config, world, boat)
            summary = summarize(config, runs)
            summary["wall_s"] = time.perf_counter() - start
            summary["cpu_s_per_run"] = [r.get("cpu_s") for r in runs]
            table["results"][name] = summary
            # The starts and drifts are the same for every estimator: one bound per table.
            table.setdefault("hold_bound", hold_bound(runs, boat))
        out["tables"].append(table)
    out["loadavg_end"] = list(os.getloadavg())
    return out


def _fmt(stats: dict[str, Any], key: str, scale: float = 1.0) -> str:
    value = stats.get(key)
    return "-" if value is None else f"{scale * value:.1f}"


def render(result: dict[str, Any]) -> str:
    """Return the markdown section of the benchmark."""
    lines = ["## Closed-loop docking (estimator in the loop, fast camera)", "",
             f"`berth bench docking` - {result['starts']} starts per row, benchmark seed "
             f"{result['seed']} (the same starts for every estimator), controller "
             f"`{result.get('controller', 'dock')}` (control/dockctl.py), motor model, "
             f"waves 0.02 m/s; load average {result['loadavg_start'][0]:.1f} -> "
             f"{result['loadavg_end'][0]:.1f}. Success: within 5 cm / 5 deg, arrival "
             "<= 0.1 m/s, no wall contact, within 90 s, still there 10 s later.", "",
             "    berth dock-mc --starts N --seed 1000 --estimator E --max-drift D --jobs 2 --json",
             ""]
    for table in result["tables"]:
        lines += [f"Drift up to {table['max_drift_mps']:.2f} m/s:", "",
                  "| estimator | docked | rate | pos median / p95 (cm) | heading median (deg) "
                  "| arrival median (m/s) | cross-track median (cm) | wall contacts | "
                  "docked by drift across the axis (<1, 1-3, >3 cm/s) | causes | wall s |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for name, s in table["results"].items():
            arrival = s["arrival_speed_mps"]["median"]
            bins = ", ".join(f"{b['docked']}/{b['starts']}" for b in s["by_lateral_drift"])
            causes = "; ".join(f"{k}: {v}" for k, v in sorted(s["causes"].items())) or "-"
            lines.append(
                f"| {name} | {s['docked']}/{s['starts']} | {100 * s['success_rate']:.0f} % | "
                f"{_fmt(s['final_position_error_m'], 'median', 100)} / "
                f"{_fmt(s['final_position_error_m'], 'p95', 100)} | "
                f"{_fmt(s['final_heading_error_deg'], 'median')} | "
                f"{'-' if arrival is None else f'{arrival:.3f}'} | "
                f"{_fmt(s['cross_track_rmse_m'], 'median', 100)} | {s['wall_contacts']} | "
                f"{bins} | {causes} | {s['wall_s']:.0f} |")
        bound = table.get("hold_bound")
        if bound and table["max_drift_mps"] > 0:
            dynamic = ", ".join(f"{b['dynamic']}/{b['starts']}" for b in bound["bins"])
            static = ", ".join(f"{b['static']}/{b['starts']}" for b in bound["bins"])
            lines += ["", "Where physics stops a hold (`tools.docking.montecarlo.hold_bound`, "
                      "these drifts): a perfect controller could hold "
                      f"{100 * bound['dynamic_rate']:.0f} % ({dynamic} by bin) with a bang-bang "
                      "dynamic hold (thrust tilted within the 5 deg tolerance, normal drift up "
                      f"to {100 * bound['dynamic_limit_mps']:.1f} cm/s, an estimate), "
                      f"{100 * bound['static_rate']:.0f} % ({static}) with weathervaning and "
                      "passive drift alone (up to "
                      f"{100 * bound['static_limit_mps']:.1f} cm/s across the axis)."]
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    print(json.dumps(run(quick=True)))
