"""The closed loop with rendered frames beside the fast camera, on the same starts.

    berth bench docking_render --json
    python -m tools.bench.docking_render

fg in the loop from the first benchmark starts of `berth bench docking` (seed 1000, no
drift), each flown twice: `--camera fast` (projected corners with the detector's measured
noise) and `--camera render` (every frame rendered, JPEG-compressed and detected by
berth's detector). The fast camera's error model is validated by what the estimator and
the controller make of it: docking outcome, final errors, and the estimate's error
against the truth (median / max) on the same runs, plus tags seen per frame. Rendering
costs ~0.3 s of CPU a frame, so 20 starts take over an hour on two cores.

Each flown run is appended to `out/bench_cache/docking_render/` as it finishes (one JSON
line; the file is keyed on the code the loop runs), with a progress line on stderr: an
interrupted run keeps what it flew, and the same command run again flies only the rest.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from tools.bench.registry import ROOT, tree_edited, tree_version

BENCH_SEED = 1000
KEYS = ("success", "failure_cause", "final_position_error_m", "final_heading_error_deg",
        "arrival_speed_mps", "estimate_error_median_m", "estimate_error_max_m", "lost_frames")


def _fly(job: tuple[tuple[float, float, float], int, str, float]) -> dict[str, Any]:
    from control.boat import load_boat
    from planning.world import default_dataset_dir, load_world
    from tools.docking.loop import LoopConfig, run_loop

    start, seed, kind, duration_s = job
    dataset = default_dataset_dir()
    world, boat = load_world(dataset / "world.yaml"), load_boat(dataset / "boat.yaml")
    cpu = time.process_time()
    result = run_loop(LoopConfig(start, estimator="fg", duration_s=duration_s, seed=seed,
                                 camera_kind=kind), world, boat)
    history = list(result.estimator.history) if result.estimator is not None else []
    tags = [r.accepted + r.rejected_total for r in history]
    out = {k: result.metrics.get(k) for k in KEYS}
    out.update({"camera": kind, "cpu_s": time.process_time() - cpu,
                "tags_per_frame": sum(tags) / len(tags) if tags else 0.0,
                "camera_counts": result.camera_counts})
    return out


CACHE = ROOT / "out" / "bench_cache" / "docking_render"
# What a flown run depends on (its outcome is cached under their committed ids).
CODE = ("control", "planning", "slam", "tags", "tools/docking", "tools/sim",
        "tools/replay", "datasets/pool_docking", "datasets/pool",
        "tools/bench/docking_render.py")


def _flown_file(duration_s: float) -> Path | None:
    """Return where this code's flown runs are kept (None: uncommitted edits, keep none)."""
    if tree_edited(*CODE):
        print("docking_render: uncommitted changes to the code it runs: flying every run, "
              "keeping none", file=sys.stderr, flush=True)
        return None
    return CACHE / f"s{BENCH_SEED}_{duration_s:g}s_{tree_version(*CODE)}.jsonl"


def _load_flown(path: Path) -> dict[tuple[int, str], dict[str, Any]]:
    """Return the runs an earlier (maybe interrupted) invocation flew, by (start, camera)."""
    done: dict[tuple[int, str], dict[str, Any]] = {}
    if not path.exists():
        return done
    for line in path.read_text().splitlines():
        try:
            entry = json.loads(line)
            done[(int(entry["start"]), str(entry["camera"]))] = entry["result"]
        except (ValueError, KeyError, TypeError):
            continue  # a line cut short by the interruption
    return done


def _fly_all(jobs_list: list[tuple[tuple[float, float, float], int, str, float]],
             indices: list[int], jobs: int, flown_path: Path | None
             ) -> tuple[list[dict[str, Any]], int]:
    """Fly every job (reusing those `flown_path` holds); return (results in job order,
    how many were reused)."""
    done = _load_flown(flown_path) if flown_path is not None else {}
    keys = [(index, job[2]) for index, job in zip(indices, jobs_list)]
    todo = [i for i, key in enumerate(keys) if key not in done]
    if flown_path is not None:
        flown_path.parent.mkdir(parents=True, exist_ok=True)
        if flown_path.exists() and not flown_path.read_bytes().endswith(b"\n"):
            with flown_path.open("a") as out:  # a line cut short: the next starts afresh
                out.write("\n")
        print(f"docking_render: {len(keys) - len(todo)} of {len(keys)} runs already flown "
              f"({flown_path})", file=sys.stderr, flush=True)
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(_fly, jobs_list[i]): i for i in todo}
        for count, future in enumerate(as_completed(futures), start=1):
            i = futures[future]
            done[keys[i]] = result = future.result()
            if flown_path is not None:
                with flown_path.open("a") as out:
                    out.write(json.dumps({"start": keys[i][0], "camera": keys[i][1],
                                          "result": result}) + "\n")
            print(f"docking_render: {count}/{len(todo)} flown (start {keys[i][0]} "
                  f"{keys[i][1]}, {result['cpu_s']:.0f} CPU s)", file=sys.stderr, flush=True)
    return [done[key] for key in keys], len(keys) - len(todo)


def run(quick: bool = False, starts: int | None = None, jobs: int = 2,
        resume: bool = True) -> dict[str, Any]:
    """Fly each start with the fast and the rendered camera.

    Args:
        quick: one start, 20 s.
        starts: the number of benchmark starts (default 4).
        jobs: processes.
        resume: keep each flown run in `CACHE` and reuse those flown by an earlier,
            interrupted invocation of the same code (False: fly all, keep nothing).
    """
    from control.boat import load_boat
    from planning.world import default_dataset_dir, load_world
    from tools.docking.montecarlo import McConfig, sample_runs

    dataset = default_dataset_dir()
    world, boat = load_world(dataset / "world.yaml"), load_boat(dataset / "boat.yaml")
    count = starts or (1 if quick else 4)
    duration_s = 20.0 if quick else 90.0
    specs = sample_runs(McConfig(starts=count, seed=BENCH_SEED, max_drift_mps=0.0),
                        world, boat)
    load_start = list(os.getloadavg())
    jobs_list = [(spec.start, spec.seed, kind, duration_s) for spec in specs
                 for kind in ("render", "fast")]
    indices = [spec.index for spec in specs for _ in ("render", "fast")]
    flown, reused = _fly_all(jobs_list, indices, jobs,
                             _flown_file(duration_s) if resume else None)
    rows: list[dict[str, Any]] = [
        {"index": spec.index, "start": list(spec.start), "render": flown[2 * i],
         "fast": flown[2 * i + 1]} for i, spec in enumerate(specs)]
    docked = {kind: sum(1 for r in flown if r["camera"] == kind and r["success"])
              for kind in ("render", "fast")}
    return {"seed": BENCH_SEED, "starts": count, "duration_s": duration_s, "rows": rows,
            "docked": docked, "reused_runs": reused,
            "loadavg_start": load_start, "load_average": list(os.getloadavg())}


def _cm(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


def render(result: dict[str, Any]) -> str:
    """Return the markdown section for a `run` result."""
    lines = ["## docking: the rendered camera beside the fast camera", "",
             f"`berth bench docking_render` (seed {result['seed']}, the first "
             f"{result['starts']} starts, no drift, fg in the loop, {result['duration_s']:g} s "
             f"runs; load {result['loadavg_start'][0]:.1f} -> {result['load_average'][0]:.1f}). "
             "Each start flown with projected corners (fast) and with rendered frames through "
             "berth's detector (render)"
             + (f"; {result['reused_runs']} of {2 * result['starts']} runs were flown by an "
                "interrupted invocation of the same code, so wall and CPU totals cover the "
                "rest only" if result.get("reused_runs") else "") + ":", "",
             "| start | camera | docked | final cm / deg | estimate error median / max cm | "
             "tags per frame | CPU s |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for row in result["rows"]:
        for kind in ("fast", "render"):
            r = row[kind]
            docked = "yes" if r["success"] else f"no ({r['failure_cause']})"
            lines.append(
                f"| {row['index']} | {kind} | {docked} | {_cm(r['final_position_error_m'])} / "
                f"{r['final_heading_error_deg']:.1f} | {_cm(r['estimate_error_median_m'])} / "
                f"{_cm(r['estimate_error_max_m'])} | {r['tags_per_frame']:.1f} | "
                f"{r['cpu_s']:.0f} |")
    d, n = result["docked"], result["starts"]
    if n >= 20:
        gap = 100.0 * (d["fast"] - d["render"]) / n
        verdict = (f"{gap:+.0f} points: {'met' if abs(gap) <= 2.0 else '**missed**'}; one "
                   f"run in {n} is {100.0 / n:.0f} points")
    else:
        verdict = f"{n} starts is a spot check, not that measurement"
    lines += ["", f"Docked: fast {d['fast']}/{n}, render {d['render']}/{n} (target: render "
              f"within 2 points of fast over 20 starts; {verdict}).", ""]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Print the section as markdown (or one JSON object)."""
    from tools.bench.registry import standalone_main

    return standalone_main("tools.bench.docking_render", __doc__ or "", run, render, argv)


if __name__ == "__main__":
    raise SystemExit(main())
