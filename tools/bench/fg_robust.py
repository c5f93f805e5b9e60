"""Benchmark fg where it must not lose: flip sources it was not built around, the platform
model, recovery after a kidnap or a long blind gap, and the update time.

All inputs are benchmark seeds (>= 1000), never used by tests or tuning.

    python -m tools.bench.fg_robust --json            # full: 10 seeds per flip source
    python -m tools.bench.fg_robust --json --quick    # 2 seeds, shorter runs
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from slam import EstimatorConfig, Platform, TagFactorKind, make_estimator
from slam.runner import feed_run, score_against_truth
from slam.synthetic import SyntheticConfig, make_run
from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tags.layout import load_tag_layout
from tags.rig import load_rig

__all__ = ["render", "run"]

POOL = Path(__file__).resolve().parents[2] / "datasets" / "pool"
ESTIMATORS = ("fg", "ekf", "pnp")
FLIP_SOURCES = (("mirror", "independent"), ("mirror", "bundle"), ("pnp", "independent"),
                ("pnp", "bundle"))


def _base() -> EstimatorConfig:
    return EstimatorConfig(layout=load_tag_layout(POOL / "world.yaml"),
                           camera=CameraModel(load_camera_info(POOL / "camera.yaml")),
                           rig=load_rig(POOL / "boat.yaml"))


def _wrong_reports(flips_csv: Path) -> dict[int, set[int]]:
    """Return stamp_ns -> ids of the reports the simulator logged as wrong."""
    wrong: dict[int, set[int]] = {}
    with flips_csv.open(newline="") as handle:
        rows = csv.DictReader(line for line in handle if not line.startswith("#"))
        for row in rows:
            wrong.setdefault(int(row["stamp_ns"]), set()).add(int(row["tag_id"]))
    return wrong


def _flip_run(source: str, mode: str, seed: int, duration_s: float) -> dict[str, Any]:
    from tools.replay.run import DetectionSource, ReplayConfig, replay
    from tools.sim.alvar import AlvarMode, FlipSource
    from tools.sim.config import SimConfig
    from tools.sim.run import run_simulation

    with tempfile.TemporaryDirectory(prefix="fg_robust_") as tmp:
        out = Path(tmp)
        sim = SimConfig(seed=seed, duration_s=duration_s, alvar=True,
                        alvar_mode=AlvarMode(mode), alvar_flips=FlipSource(source),
                        images=False, progress=False)
        with contextlib.redirect_stdout(io.StringIO()):
            summary = run_simulation(sim, out)
        result = replay(ReplayConfig(bags=(summary.bag_path,), estimators=ESTIMATORS,
                                     detections=DetectionSource.PRECOMPUTED,
                                     write_mcap=False, progress=False))
        wrong = _wrong_reports(out / "flips.csv")
    row: dict[str, Any] = {"seed": seed, "wrong_reports": sum(len(v) for v in wrong.values())}
    for estimator_run in result.runs:
        metrics = estimator_run.metrics
        stats: dict[str, Any] = {
            "rmse_m": metrics["ape_translation_m"]["rmse"],
            "max_m": metrics["ape_translation_m"]["max"],
            "worst_1s_m": metrics["max_error_1s_window_m"],
            "rejected": metrics["observations_rejected"],
            "tags": metrics["tag_observations"],
        }
        history = estimator_run.history
        if history is not None and estimator_run.name == "fg":
            correct_rejected = flips_accepted = 0
            for report in history:
                bad = wrong.get(report.stamp_ns, set())
                rejected = set(report.rejected_tag_ids)
                correct_rejected += len(rejected - bad)
                flips_accepted += len(bad - rejected)
            stats["correct_rejected"] = correct_rejected
            stats["flips_accepted"] = flips_accepted
        row[estimator_run.name] = stats
    return row


def flips(seeds: Sequence[int], duration_s: float) -> dict[str, Any]:
    """Return fg/ekf/pnp per flip source and seed on simulated ar_track_alvar runs."""
    out: dict[str, Any] = {}
    for source, mode in FLIP_SOURCES:
        rows = [_flip_run(source, mode, seed, duration_s) for seed in seeds]
        out[f"{source}-{mode}"] = rows
    return out


def platform(seeds: Sequence[int], duration_s: float) -> dict[str, Any]:
    """Return z bias and RMSE with base_link 3 cm above the waterline, per platform model."""
    base = replace(_base(), tag_factor=TagFactorKind.POSE)
    variants: dict[str, dict[str, Any]] = {
        "water, base_height_m 0 (before)": {},
        "water, base_height_m 0.03 (boat.yaml)": {"base_height_m": 0.03},
        "water, surface height estimated": {"water_plane_sigma_m": 0.1},
        "free": {"platform": Platform.FREE},
    }
    out: dict[str, Any] = {name: [] for name in variants}
    for seed in seeds:
        run = make_run(base.layout, base.camera, base.rig,
                       SyntheticConfig(duration_s=duration_s, seed=seed, base_height_m=0.03))
        truth = {p.stamp_ns: p.T_map_base for p in run.truth}
        for name, settings in variants.items():
            trajectory = feed_run(make_estimator("fg", replace(base, **settings)), run)
            errors = score_against_truth(trajectory, run, skip_s=1.0)
            dz = [trajectory.pose(i).translation()[2] - truth[int(s)].translation()[2]
                  for i, s in enumerate(trajectory.stamps_ns) if int(s) in truth]
            out[name].append({"seed": seed, "rmse_m": errors.rmse_m(),
                              "z_bias_m": float(np.mean(dz[15:]))})
    return out


def _recovery(config: SyntheticConfig, back_at_s: float) -> dict[str, Any]:
    base = _base()
    run = make_run(base.layout, base.camera, base.rig, config)
    out: dict[str, Any] = {"seed": config.seed}
    cases: list[tuple[str, dict[str, Any]]] = [
        ("fg", {}), ("fg, no relocalization", {"relocalize_after_s": None}), ("ekf", {})]
    for name, settings in cases:
        estimator = make_estimator(name.split(",")[0], replace(base, **settings))
        errors = score_against_truth(feed_run(estimator, run), run, skip_s=1.0)
        t_s = errors.stamps_ns * 1e-9
        bad = np.where((t_s >= back_at_s) & (errors.translation_m > 0.05))[0]
        out[name] = {"recovery_s": float(t_s[bad[-1]] - back_at_s) if len(bad) else 0.0,
                     "final_m": float(errors.translation_m[-1]),
                     "reinitialisations": len(estimator.history.reinitialisation_stamps_ns())}
    return out


def recovery(seeds: Sequence[int]) -> dict[str, Any]:
    """Return recovery times after a 1 m kidnap (0.3 s blind) and a 30 s blind gap."""
    kidnap = [_recovery(SyntheticConfig(duration_s=8.0, seed=s, blind_s=((3.0, 3.3),),
                                        kidnap_at_s=3.1, kidnap_offset_m=(1.0, 0.0, 0.0)),
                        3.3) for s in seeds]
    blind = [_recovery(SyntheticConfig(duration_s=36.0, seed=s, blind_s=((3.0, 33.0),)), 33.0)
             for s in seeds]
    return {"kidnap_1m": kidnap, "blind_30s": blind}


def latency(seed: int, duration_s: float) -> dict[str, Any]:
    """Return fg update wall and CPU time percentiles on a 15 Hz corner run (1280x720)."""
    base = _base()
    run = make_run(base.layout, base.camera, base.rig,
                   SyntheticConfig(duration_s=duration_s, seed=seed, camera_hz=15.0))
    estimator = make_estimator("fg", base)
    load_before = os.getloadavg()
    feed_run(estimator, run)
    wall = estimator.history.update_ms()[15:]
    cpu = estimator.history.update_cpu_ms()[15:]
    tags = [len(obs) for _, obs in run.frames]
    return {"seed": seed, "frames": len(wall), "tags_per_frame": float(np.mean(tags)),
            "resolution": list(base.camera.size),
            "wall_ms": {"median": float(np.median(wall)), "p99": float(np.percentile(wall, 99))},
            "cpu_ms": {"median": float(np.median(cpu)), "p99": float(np.percentile(cpu, 99))},
            "loadavg_before": list(load_before), "loadavg_after": list(os.getloadavg())}


# `berth bench all` leaves out "flips": the per-source table is the `flips` benchmark's;
# `python -m tools.bench.fg_robust --parts flips,...` adds the flip-log counts.
def run(quick: bool = False, parts: Sequence[str] = ("platform", "recovery",
                                                    "latency")) -> dict[str, Any]:
    """Run the benchmark; return JSON-able results with seeds and load average."""
    start = time.time()
    # Three seeds in the full run keep `berth bench all` within its budget; the per-source
    # RMSE / max / worst-1 s table over ten seeds is the `flips` benchmark's.
    seeds = [1000, 1001] if quick else [1000, 1001, 1002]
    result: dict[str, Any] = {"seeds": seeds, "quick": quick,
                              "loadavg_start": list(os.getloadavg())}
    if "flips" in parts:
        result["flips"] = flips(seeds, 20.0 if quick else 30.0)
    if "platform" in parts:
        result["platform"] = platform(seeds, 10.0 if quick else 20.0)
    if "recovery" in parts:
        result["recovery"] = recovery(seeds)
    if "latency" in parts:
        result["latency"] = latency(seeds[0], 20.0 if quick else 60.0)
    result["loadavg_end"] = list(os.getloadavg())
    result["wall_s"] = time.time() - start
    return result


def _mean(rows: list[dict[str, Any]], *keys: str) -> float:
    values = []
    for row in rows:
        value: Any = row
        for key in keys:
            value = value.get(key) if isinstance(value, dict) else None
        if value is not None:
            values.append(float(value))
    return float(np.mean(values)) if values else float("nan")


def render(result: dict[str, Any]) -> str:
    """Return the markdown section of the benchmark."""
    quick = " --quick" if result.get("quick") else ""
    lines = ["## fg robustness (`python -m tools.bench.fg_robust --json" + quick + "`)", "",
             f"Benchmark seeds {result['seeds']}; load average at start "
             f"{', '.join(f'{v:.1f}' for v in result['loadavg_start'])}.", ""]
    if "flips" in result:
        lines += ["| flip source | est | RMSE cm | max cm | worst 1 s cm | rejected | "
                  "correct rejected | flips accepted | wrong reports |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for source, rows in result["flips"].items():
            for name in ESTIMATORS:
                lines.append(
                    f"| {source} | {name} | {_mean(rows, name, 'rmse_m') * 100:.2f} | "
                    f"{_mean(rows, name, 'max_m') * 100:.2f} | "
                    f"{_mean(rows, name, 'worst_1s_m') * 100:.2f} | "
                    f"{_mean(rows, name, 'rejected'):.0f} | "
                    + (f"{_mean(rows, name, 'correct_rejected'):.0f} | "
                       f"{_mean(rows, name, 'flips_accepted'):.0f} | " if name == "fg"
                       else "- | - | ")
                    + f"{_mean(rows, 'wrong_reports'):.0f} |")
        lines += ["", "Means over seeds; counts per run.", ""]
    if "platform" in result:
        lines += ["| platform model (base_link 3 cm above water, pose tags) | RMSE cm | "
                  "z bias cm |", "|---|---|---|"]
        for name, rows in result["platform"].items():
            lines.append(f"| {name} | {_mean(rows, 'rmse_m') * 100:.2f} | "
                         f"{_mean(rows, 'z_bias_m') * 100:.2f} |")
        lines.append("")
    if "recovery" in result:
        lines += ["| case | estimator | recovery s (mean / worst) | final cm | reinits |",
                  "|---|---|---|---|---|"]
        for case, rows in result["recovery"].items():
            for name in ("fg", "fg, no relocalization", "ekf"):
                worst = max(r[name]["recovery_s"] for r in rows)
                lines.append(f"| {case} | {name} | {_mean(rows, name, 'recovery_s'):.2f} / "
                             f"{worst:.2f} | {_mean(rows, name, 'final_m') * 100:.2f} | "
                             f"{_mean(rows, name, 'reinitialisations'):.1f} |")
        lines.append("")
    if "latency" in result:
        lat = result["latency"]
        lines += [f"fg update at 15 Hz, {lat['resolution'][0]}x{lat['resolution'][1]}, "
                  f"{lat['tags_per_frame']:.1f} tags/frame: wall median "
                  f"{lat['wall_ms']['median']:.2f} ms, p99 {lat['wall_ms']['p99']:.2f} ms; CPU "
                  f"median {lat['cpu_ms']['median']:.2f} ms, p99 {lat['cpu_ms']['p99']:.2f} ms "
                  f"(load {lat['loadavg_before'][0]:.1f} -> {lat['loadavg_after'][0]:.1f}).", ""]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Run from the command line; print markdown or JSON."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--parts", default="flips,platform,recovery,latency")
    args = parser.parse_args(argv)
    result = run(args.quick, tuple(args.parts.split(",")))
    if args.json:
        json.dump(result, sys.stdout, default=str)
        sys.stdout.write("\n")
    else:
        print(render(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
