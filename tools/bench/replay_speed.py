"""Replay speed: `berth replay` against the recording's own clock, with peak RSS.

    berth bench replay_speed --json
    python -m tools.bench.replay_speed [--quick]

Three simulated docking recordings (benchmark seed 1000), each replayed with fg in its own
`berth replay` process, as a user runs it:

- 1920x1080 JPEG at 30 Hz, detection in the images (issue 13 target >= 1.5x real time);
- 1280x720 JPEG at 15 Hz, the rig's camera (target >= 6x);
- precomputed detections (ar_track_alvar poses, no images; target >= 200x).

The speed is the recording's length over the replay's wall time (`realtime_factor` in the
run's metrics.json: the streaming loop, bag open to last message, without interpreter
start-up); peak RSS is the replay process's high-water mark. The recordings are rendered
once and kept under `out/bench_cache/replay_speed/` (rendering a 1080p run takes minutes;
its pixels depend only on the seed and the code, and the cache key names the seed and
the content of tools/sim, the lens model and the dataset, so a renderer change re-renders).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from tools.bench.seeds import FIRST_BENCHMARK_SEED

ROOT = Path(__file__).resolve().parents[2]
CACHE = ROOT / "out" / "bench_cache" / "replay_speed"

# name: (resolution, fps, images, duration_s, target realtime factor)
CASES: dict[str, tuple[tuple[int, int], float, bool, float, float]] = {
    "1080p30_images": ((1920, 1080), 30.0, True, 10.0, 1.5),
    "720p15_images": ((1280, 720), 15.0, True, 20.0, 6.0),
    "precomputed": ((1280, 720), 15.0, False, 300.0, 200.0),
}
QUICK_DURATION_S = {"1080p30_images": 3.0, "720p15_images": 4.0, "precomputed": 40.0}


def _sim_version() -> str:
    """Content hash of what the rendered pixels depend on: the simulator and the lens model
    (git tree/blob ids, so a commit elsewhere keeps the cache)."""
    from tools.bench.registry import tree_version

    return tree_version("tools/sim", "tags/camera.py", "datasets/pool")


def _recording(name: str, duration_s: float, seed: int) -> Path:
    """Render (or reuse) one case's recording; return its folder."""
    from tools.sim.config import SimConfig
    from tools.sim.run import run_simulation

    resolution, fps, images, _, _ = CASES[name]
    folder = CACHE / f"{name}_s{seed}_{duration_s:g}s_{_sim_version()}"
    if (folder / "done").exists():
        return folder
    partial = folder.with_name(folder.name + ".partial")
    import shutil

    if partial.exists():  # an interrupted render: start it again
        shutil.rmtree(partial)
    config = SimConfig(seed=seed, duration_s=duration_s, fps=fps, resolution=resolution,
                       images=images, alvar=not images, progress=False)
    run_simulation(config, partial)
    (partial / "done").write_text("ok\n")
    if folder.exists():
        shutil.rmtree(folder)
    partial.rename(folder)
    return folder


def _replay(folder: Path, out: Path) -> dict[str, Any]:
    bag = next(p for p in sorted(folder.iterdir()) if p.suffix in (".bag", ".mcap"))
    cmd = [sys.executable, "-m", "tools.cli.main", "replay", str(bag), "--estimator", "fg",
           "--no-mcap", "--out", str(out), "--json"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, check=False,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    process_wall_s = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"berth replay {bag} failed: {proc.stderr.strip()[-500:]}")
    metrics = json.loads((out / "metrics.json").read_text())
    return {"bag": str(bag.relative_to(ROOT)) if bag.is_relative_to(ROOT) else str(bag),
            "duration_s": metrics.get("duration_s"), "wall_s": metrics.get("wall_s"),
            "process_wall_s": process_wall_s,
            "realtime_factor": metrics.get("realtime_factor"),
            "peak_rss_mb": metrics.get("peak_rss_mb"),
            "detect_ms": metrics.get("detect_ms"), "update_ms": metrics.get("update_ms"),
            "ape_rmse_m": (metrics.get("ape_translation_m") or {}).get("rmse")}


def run(quick: bool = False) -> dict[str, Any]:
    """Render (cached) and replay each case; return speeds, RSS and targets."""
    import tempfile

    seed = FIRST_BENCHMARK_SEED
    cases: dict[str, Any] = {}
    load_before = list(os.getloadavg())
    with tempfile.TemporaryDirectory(prefix="berth-replay-speed-") as tmp:
        for name, (resolution, fps, images, duration_s, target) in CASES.items():
            duration = QUICK_DURATION_S[name] if quick else duration_s
            t0 = time.perf_counter()
            folder = _recording(name, duration, seed)
            render_s = time.perf_counter() - t0
            row = _replay(folder, Path(tmp) / name)
            row.update({"resolution": list(resolution), "fps": fps, "images": images,
                        "target_realtime_factor": target, "render_or_cache_s": render_s,
                        "loadavg_after": list(os.getloadavg())})
            row["met"] = bool(row["realtime_factor"] is not None
                              and row["realtime_factor"] >= target)
            cases[name] = row
    return {"seed": seed, "quick": quick, "cases": cases, "loadavg_before": load_before,
            "loadavg_after": list(os.getloadavg())}


def render(result: dict[str, Any]) -> str:
    """Markdown section: speed and peak RSS per case, beside the targets."""
    lines = ["## replay speed: detection + fg against the recording's clock", "",
             f"`berth bench replay_speed` — benchmark seed {result['seed']}, one "
             "`berth replay --estimator fg --no-mcap` process per recording; 1-min load "
             f"average {result['loadavg_before'][0]:.2f} -> "
             f"{result['loadavg_after'][0]:.2f}.", "",
             "| recording | length s | replay wall s | speed (x real time) | target | "
             "peak RSS MB | detect ms/frame | fg APE RMSE cm |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for row in result["cases"].values():
        width, height = row["resolution"]
        label = (f"{width}x{height} JPEG @ {row['fps']:g} Hz" if row["images"]
                 else "precomputed detections (ar_track_alvar)")
        detect = row.get("detect_ms")
        detect_s = (f"{detect['median']:.1f}" if isinstance(detect, dict)
                    and detect.get("median") is not None else "-")
        ape = row.get("ape_rmse_m")
        verdict = "met" if row["met"] else "**missed**"
        lines.append(
            f"| {label} | {row['duration_s']:.0f} | {row['wall_s']:.1f} | "
            f"{row['realtime_factor']:.1f} | >= {row['target_realtime_factor']:g} "
            f"({verdict}) | {row['peak_rss_mb']:.0f} | {detect_s} | "
            f"{'-' if ape is None else f'{ape * 100:.2f}'} |")
    lines += ["", "Speed is the recording's length over the streaming loop's wall time "
              "(interpreter start-up excluded; `process_wall_s` in the JSON includes it). "
              "The recordings are rendered once and cached in out/bench_cache/.", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    from tools.bench.registry import standalone_main

    sys.exit(standalone_main("python -m tools.bench.replay_speed", __doc__ or "", run,
                             render))
