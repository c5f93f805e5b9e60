"""Sweeps on one machine: local --jobs 1 vs 2 vs Ray, and an archive re-scored on Ray.

    berth bench sweep --json
    python -m tools.bench.sweep

Docking: the same 1000 truth-in-the-loop docking starts (benchmark seed 1000, drift up to
0.1 m/s, 60 s runs; the true state stands in for the fast camera, so the figure is the
executors' overhead and scaling, not the estimator's cost) through `run_sweep` with the
local executor at --jobs 1 and 2 and with Ray (started first; its start-up is timed on its
own). Every executor's results must equal --jobs 1's (cpu_s aside).

Archive: M short simulated recordings (benchmark seeds 1000.., 20 s, ar_track_alvar
detections, no images) re-scored with fg on Ray through one replay job, and each also with
`berth replay --json` in its own process; the metrics (timings aside) must be identical.

Per-item costs (CPU s) feed the cluster estimate in docs/cluster.md.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tools.bench.seeds import FIRST_BENCHMARK_SEED

TIMING_KEYS = {"wall_s", "realtime_factor", "update_ms", "update_cpu_ms", "peak_rss_mb",
               "process", "process_wide", "detect_ms", "cpu_s"}
"""Keys that measure the run rather than its result (excluded from the identity checks)."""

DOCKING_STARTS = 1000
"""Issue 16's size: a 1000-start docking sweep (~10 min of one core for truth runs here)."""


def _results(out: Path) -> dict[str, dict[str, Any]]:
    from tools.sweep.executors import read_results

    return {k: {m: v for m, v in r["result"].items() if m not in TIMING_KEYS}
            for k, r in read_results(out / "results.jsonl").items() if r["status"] == "done"}


def _docking(starts: int, root: Path) -> dict[str, Any]:
    from tools.sweep.executors import run_sweep, start_ray
    from tools.sweep.job import parse_job

    job = {"kind": "docking", "seed": FIRST_BENCHMARK_SEED, "starts": starts,
           "drifts_mps": [0.1], "estimators": ["truth"], "duration_s": 60.0}
    items = list(parse_job(job, base_dir=Path(".")).items)
    walls: dict[str, float] = {}
    results: dict[str, dict[str, dict[str, Any]]] = {}
    for name, executor, jobs in (("local_jobs1", "local", 1), ("local_jobs2", "local", 2)):
        outcome = run_sweep(items, root / name, executor=executor, jobs=jobs)
        walls[name] = outcome.wall_s
        results[name] = _results(root / name)
    import ray

    t0 = time.perf_counter()
    start_ray(None)
    ray_start_s = time.perf_counter() - t0
    try:
        outcome = run_sweep(items, root / "ray", executor="ray")
        walls["ray"] = outcome.wall_s
        results["ray"] = _results(root / "ray")
    finally:
        ray.shutdown()
    from tools.sweep.executors import read_results

    cpu = [float(r["result"]["cpu_s"]) for r in read_results(
        root / "local_jobs1" / "results.jsonl").values() if r["status"] == "done"]
    reference = results["local_jobs1"]
    return {"starts": starts, "seed": FIRST_BENCHMARK_SEED, "wall_s": walls,
            "ray_start_s": ray_start_s,
            "speedup_jobs2": walls["local_jobs1"] / walls["local_jobs2"],
            "ray_vs_jobs2": walls["ray"] / walls["local_jobs2"],
            "identical": {name: results[name] == reference and len(reference) == starts
                          for name in ("local_jobs2", "ray")},
            "docked": sum(1 for r in reference.values() if r.get("success")),
            "item_cpu_s_median": statistics.median(cpu) if cpu else None}


def _archive(bags: int, root: Path) -> dict[str, Any]:
    from tools.sweep.executors import read_results, run_sweep
    from tools.sweep.job import parse_job

    berth = [sys.executable, "-m", "tools.cli.main"]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    seeds = [FIRST_BENCHMARK_SEED + i for i in range(bags)]
    t0 = time.perf_counter()
    for seed in seeds:
        subprocess.run([*berth, "sim", "--seed", str(seed), "--alvar", "--no-images",
                        "--duration", "20", "--out", str(root / "archive" / f"run{seed}")],
                       check=True, capture_output=True, env=env)
    sim_s = time.perf_counter() - t0
    setting = {"estimator": "fg", "detections": "precomputed"}
    job = {"kind": "replay", "bags": [str(root / "archive" / "*" / "run.bag")],
           "settings": [setting]}
    items = list(parse_job(job, base_dir=Path(".")).items)
    from tools.sweep.executors import start_ray

    start_ray(None)
    import ray

    try:
        outcome = run_sweep(items, root / "rescore", executor="ray")
    finally:
        ray.shutdown()
    swept = {r["item"]["bag"]: r for r in read_results(root / "rescore" / "results.jsonl")
             .values()}
    same = 0
    direct_wall = 0.0
    differences: list[str] = []
    for bag in sorted(swept):
        t1 = time.perf_counter()
        done = subprocess.run([*berth, "replay", bag, "--estimator", "fg", "--detections",
                               "precomputed", "--no-mcap", "--json"],
                              capture_output=True, text=True, env=env)
        direct_wall += time.perf_counter() - t1
        if done.returncode != 0 or swept[bag]["status"] != "done":
            differences.append(f"{Path(bag).parent.name}: failed")
            continue
        direct = {k: v for k, v in json.loads(done.stdout).items() if k not in TIMING_KEYS}
        mine = {k: v for k, v in swept[bag]["result"].items() if k not in TIMING_KEYS}
        if direct == mine:
            same += 1
        else:
            keys = sorted(k for k in set(direct) | set(mine) if direct.get(k) != mine.get(k))
            differences.append(f"{Path(bag).parent.name}: {', '.join(keys[:4])}")
    rmse = [r["result"]["ape_translation_m"]["rmse"] for r in swept.values()
            if r["status"] == "done" and r["result"].get("ape_translation_m")]
    cpu = [float(r["wall_s"]) for r in swept.values() if r.get("wall_s") is not None]
    return {"bags": bags, "seeds": seeds, "duration_s": 20.0, "sim_s": sim_s,
            "ray_wall_s": outcome.wall_s, "direct_wall_s": direct_wall,
            "identical": same, "differences": differences,
            "fg_rmse_cm_median": 100 * statistics.median(rmse) if rmse else None,
            "item_wall_s_median": statistics.median(cpu) if cpu else None}


def run(quick: bool = False) -> dict[str, Any]:
    """Time the executors on docking starts and re-score an archive on Ray."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return {"skipped": "Ray is not installed (pip install 'berth[cluster]')",
                "load_average": list(os.getloadavg())}
    load_before = list(os.getloadavg())
    with tempfile.TemporaryDirectory(prefix="berth-bench-sweep-") as tmp:
        root = Path(tmp)
        docking = _docking(8 if quick else DOCKING_STARTS, root / "dock")
        archive = _archive(4 if quick else 20, root / "rescore")
    return {"quick": quick, "docking": docking, "archive": archive, "cpus": os.cpu_count(),
            "load_average_before": load_before, "load_average": list(os.getloadavg())}


def render(result: dict[str, Any]) -> str:
    """Return the markdown section for a `run` result."""
    lines = ["## scale-out: sweep executors and archive re-scoring", ""]
    if "skipped" in result:
        return "\n".join([*lines, f"Skipped: {result['skipped']}.", ""])
    d, a = result["docking"], result["archive"]
    w = d["wall_s"]
    same = ", ".join(f"{k}: {'yes' if v else 'NO'}" for k, v in d["identical"].items())
    load0, load1 = result["load_average_before"][0], result["load_average"][0]
    per_node_h = d["item_cpu_s_median"] * 1000 / 3600 if d["item_cpu_s_median"] else None
    lines += [
        f"`berth bench sweep` ({result['cpus']} cores, load {load0:.1f} -> {load1:.1f}). "
        f"{d['starts']} truth-in-the-loop docking starts (seed {d['seed']}, drift <= 0.1 "
        "m/s, 60 s runs), the same items on each executor:", "",
        "| executor | wall s | speed-up vs local --jobs 1 |", "| --- | --- | --- |",
        f"| local --jobs 1 | {w['local_jobs1']:.1f} | 1.00 |",
        f"| local --jobs 2 | {w['local_jobs2']:.1f} | {d['speedup_jobs2']:.2f}x |",
        f"| Ray (local instance, after its {d['ray_start_s']:.1f} s start) | {w['ray']:.1f} "
        f"| {w['local_jobs1'] / w['ray']:.2f}x (wall {d['ray_vs_jobs2']:.2f}x --jobs 2's) |", "",
        f"Targets: --jobs 2 >= 1.8x --jobs 1; Ray within 15 % of local. Results identical "
        f"to --jobs 1 ({same}); {d['docked']}/{d['starts']} docked. Median item "
        f"{d['item_cpu_s_median']:.2f} CPU s"
        + (f" (1000 starts = {per_node_h:.2f} CPU h)." if per_node_h else "."), "",
        f"Archive: {a['bags']} recordings of {a['duration_s']:g} s (seeds {a['seeds'][0]}-"
        f"{a['seeds'][-1]}, ar_track_alvar detections) re-scored with fg on Ray in "
        f"{a['ray_wall_s']:.1f} s vs {a['direct_wall_s']:.1f} s as one `berth replay` process "
        f"each; **{a['identical']}/{a['bags']} identical** (metrics, timings aside)"
        + (f"; differences: {'; '.join(a['differences'])}" if a["differences"] else "")
        + f". fg APE RMSE median {a['fg_rmse_cm_median']:.2f} cm.", ""]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Print the section as markdown (or one JSON object)."""
    from tools.bench.registry import standalone_main

    return standalone_main("tools.bench.sweep", __doc__ or "", run, render, argv)


if __name__ == "__main__":
    raise SystemExit(main())
