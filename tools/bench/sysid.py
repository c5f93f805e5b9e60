"""System identification recovery: drag D1..D5 and motor gains from 60 s, 5 Hz pose logs.

    berth bench sysid --json
    python -m tools.bench.sysid

Per benchmark seed (>= 1000; the excitation and the fit were tuned on seeds 1-8): a
simulated excitation run (tools/sysid/excitation.py: random throttle steps ahead and
astern, the dock-sim plant with 3 % thrust noise, drift up to 0.05 m/s and 0.02 m/s
waves, poses at 5 Hz with 1 cm / 0.01 rad noise) of the boat in datasets/pool/boat.yaml,
then `control.sysid.fit` from a starting guess with every parameter scaled by a random
factor in [0.5, 2] (log-uniform, drawn from the seed).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from control.boat import load_boat
from control.sysid import SysidConfig, fit, parameters_of
from planning.world import default_dataset_dir
from tools.bench.seeds import BENCHMARK_SEEDS
from tools.sysid.excitation import ExcitationConfig, simulate_excitation

TARGET_PCT = 10.0
SEEDS = BENCHMARK_SEEDS
QUICK_SEEDS = SEEDS[:1]
TARGETED = ("D1", "D2", "D3", "D4", "D5", "left_gain", "right_gain", "right_gain_low",
            "reverse_fraction")


def recover(seed: int, duration_s: float = 60.0, pose_rate_hz: float = 5.0
            ) -> dict[str, Any]:
    """Simulate one excitation run, fit it, and return truth, estimates and errors."""
    boat = load_boat(default_dataset_dir() / "boat.yaml")
    log, drift = simulate_excitation(boat, ExcitationConfig(
        duration_s=duration_s, pose_rate_hz=pose_rate_hz, seed=seed))
    truth = {**parameters_of(boat), **drift}
    rng = np.random.default_rng([seed, 7])
    start = {name: value * float(np.exp(rng.uniform(math.log(0.5), math.log(2.0))))
             for name, value in parameters_of(boat).items() if not name.startswith("current")}
    clock = time.perf_counter()
    result = fit(log, boat, SysidConfig(), initial=start)
    wall = time.perf_counter() - clock
    rows = {}
    for name, value, std, first in zip(result.names, result.values, result.std,
                                       result.initial, strict=True):
        true = truth[name]
        rows[name] = {"true": true, "value": value, "std": std, "initial": first,
                      "error_pct": 100.0 * (value - true) / abs(true) if true else None,
                      "std_pct": 100.0 * std / abs(true) if true else None}
    return {"seed": seed, "poses": result.poses, "segments": result.segments,
            "residual_rms_m": result.residual_rms_m, "converged": result.success,
            "fit_wall_s": wall, "parameters": rows}


def run(quick: bool = False) -> dict[str, Any]:
    """Return the recovery table over the benchmark seeds (JSON-able)."""
    loadavg_before = list(os.getloadavg())
    seeds = QUICK_SEEDS if quick else SEEDS
    runs = [recover(seed) for seed in seeds]
    summary = {}
    for name in TARGETED:
        rows = [r["parameters"][name] for r in runs if name in r["parameters"]]
        if not rows:
            continue
        errors = np.abs([row["error_pct"] for row in rows])
        summary[name] = {
            "true": rows[0]["true"], "fitted_median": float(np.median([row["value"]
                                                                      for row in rows])),
            "abs_error_pct_median": float(np.median(errors)),
            "abs_error_pct_max": float(np.max(errors)),
            "std_pct_median": float(np.median([row["std_pct"] for row in rows])),
            "within_target": int(np.sum(errors <= TARGET_PCT)), "runs": len(rows)}
    # The drift differs per seed and is small: its error in m/s, not in percent.
    drift_error = [math.hypot(r["parameters"]["current_x_mps"]["value"]
                              - r["parameters"]["current_x_mps"]["true"],
                              r["parameters"]["current_y_mps"]["value"]
                              - r["parameters"]["current_y_mps"]["true"]) for r in runs]
    z_scores = [r["parameters"][n]["error_pct"] / r["parameters"][n]["std_pct"]
                for r in runs for n in TARGETED if n in r["parameters"]]
    all_within = sum(all(abs(r["parameters"][n]["error_pct"]) <= TARGET_PCT
                         for n in TARGETED if n in r["parameters"]) for r in runs)
    return {"seeds": list(seeds), "duration_s": 60.0, "pose_rate_hz": 5.0,
            "pose_noise": {"position_m": 0.01, "heading_rad": 0.01},
            "initial_guess": "each parameter x U_log[0.5, 2] from the seed",
            "target_pct": TARGET_PCT, "summary": summary,
            "error_over_sigma_rms": float(np.sqrt(np.mean(np.square(z_scores)))),
            "drift_error_mps": {"median": float(np.median(drift_error)),
                                "max": float(np.max(drift_error))}, "runs_all_within_target":
            int(all_within), "runs": runs,
            "fit_wall_s_median": float(np.median([r["fit_wall_s"] for r in runs])),
            "loadavg_before": loadavg_before, "loadavg_after": list(os.getloadavg())}


def render(result: dict[str, Any]) -> str:
    """Return the markdown section for a `run` result."""
    seeds = result["seeds"]
    lines = ["## control: system identification (drag and motor gains)", "",
             f"`berth bench sysid` — benchmark seeds {seeds[0]}-{seeds[-1]} "
             f"({len(seeds)} runs; the excitation and fit were tuned on seeds 1-8): "
             f"{result['duration_s']:.0f} s simulated excitation logs, poses at "
             f"{result['pose_rate_hz']:g} Hz with 1 cm / 0.01 rad noise, drift and waves; "
             "output-error multiple-shooting fit (`berth sysid`) from a starting guess "
             "scaled x0.5-x2 per parameter. Median fit "
             f"{result['fit_wall_s_median']:.1f} s (load "
             f"{result['loadavg_before'][0]:.1f}).", "",
             "| parameter | simulator | fitted (median) | median abs error | max abs error "
             f"| median 1-sigma | within {result['target_pct']:g} % |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, s in result["summary"].items():
        lines.append(f"| {name} | {s['true']:.4g} | {s['fitted_median']:.4g} | "
                     f"{s['abs_error_pct_median']:.1f} % | {s['abs_error_pct_max']:.2f} % | "
                     f"{s['std_pct_median']:.1f} % | {s['within_target']}/{s['runs']} |")
    drift = result["drift_error_mps"]
    lines += ["", f"Every drag term and motor gain within {result['target_pct']:g} % in "
              f"{result['runs_all_within_target']} of {len(result['runs'])} runs. The water "
              "current is a fitted nuisance: error against the steady drift (the waves on "
              f"top are not modelled) median {1000 * drift['median']:.1f} mm/s, max "
              f"{1000 * drift['max']:.1f} mm/s. The 1-sigma figures are the Jacobian's "
              "(scaled by the residual variance and its lag-1 correlation); error / sigma "
              f"has RMS {result['error_over_sigma_rms']:.2f} over all runs and parameters "
              "(1 for honest sigmas). D3 (the sway coupling D3 |v| r) is the weakly "
              "excited term."]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Print the section as markdown (or one JSON object)."""
    from tools.bench.registry import standalone_main

    return standalone_main("tools.bench.sysid", __doc__ or "", run, render, argv)


if __name__ == "__main__":
    raise SystemExit(main())
