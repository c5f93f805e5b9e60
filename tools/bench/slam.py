"""Benchmark the estimators on synthetic runs: accuracy with and without flips, the cost
of each design choice, and update time over a long run.

    berth bench slam --json                     # benchmark seeds 1000-1004, 5 min long run
    berth bench slam --quick                    # 1 seed, short runs
    python -m tools.bench.slam --choices --json # design-choice ablations (dev seeds)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from slam import EstimatorConfig, Mode, Platform, RobustKernel, TagFactorKind, make_estimator
from slam.runner import feed_run, score_against_truth
from slam.synthetic import FlipStyle, SyntheticConfig, SyntheticRun, make_run
from slam.trajectory import Trajectory
from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tags.layout import load_tag_layout
from tags.rig import load_rig
from tools.bench.seeds import benchmark_seeds
from tools.procstat import peak_rss_mb

POOL = Path(__file__).resolve().parents[2] / "datasets" / "pool"

VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "fg-corners": ("fg", {"tag_factor": TagFactorKind.CORNERS}),
    "fg-pose": ("fg", {"tag_factor": TagFactorKind.POSE}),
    "fg-both": ("fg", {"tag_factor": TagFactorKind.BOTH}),
    "fg-corners-smoother": ("fg", {"tag_factor": TagFactorKind.CORNERS,
                                   "mode": Mode.SMOOTHER}),
    "fg-pose-smoother": ("fg", {"tag_factor": TagFactorKind.POSE, "mode": Mode.SMOOTHER}),
    "ekf": ("ekf", {}),
    "ekf-median5": ("ekf", {"ekf_median_window": 5}),
    "pnp": ("pnp", {}),
}

CHOICES: dict[str, dict[str, Any]] = {
    "corners-lag5": {"tag_factor": TagFactorKind.CORNERS, "lag_s": 5.0},
    "corners-lag2": {"tag_factor": TagFactorKind.CORNERS, "lag_s": 2.0},
    "corners-no-water-prior": {"tag_factor": TagFactorKind.CORNERS, "platform": Platform.FREE},
    "corners-extra-iteration": {"tag_factor": TagFactorKind.CORNERS, "extra_iterations": 1},
    **{f"pose-{k.value}": {"tag_factor": TagFactorKind.POSE, "robust_kernel": k}
       for k in RobustKernel},
    **{f"corners-{k.value}": {"tag_factor": TagFactorKind.CORNERS, "robust_kernel": k}
       for k in (RobustKernel.NONE, RobustKernel.HUBER, RobustKernel.DCS)},
}


def _score(name: str, config: EstimatorConfig, run: SyntheticRun) -> dict[str, float]:
    estimator = make_estimator(name, config)
    start = time.perf_counter()
    trajectory = feed_run(estimator, run)
    wall_s = time.perf_counter() - start
    errors = score_against_truth(trajectory, run, skip_s=1.0)
    ms = estimator.history.update_ms()
    cpu = estimator.history.update_cpu_ms()
    flipped = np.isin(errors.stamps_ns.astype(np.int64),
                      np.array(sorted(run.flipped_stamps_ns), dtype=np.int64))
    return {
        "rmse_m": errors.rmse_m(), "max_m": errors.max_m(),
        "rotation_rmse_deg": errors.rotation_rmse_deg(),
        "heading_rmse_deg": errors.heading_rmse_deg(),
        "max_error_1s_window_m": errors.max_window_rms_m(1.0),
        "max_during_flips_m": float(errors.translation_m[flipped].max()) if flipped.any()
        else float("nan"),
        "update_ms_median": float(np.median(ms)), "update_ms_p99": float(np.percentile(ms, 99)),
        "update_cpu_ms_median": float(np.median(cpu)),
        "update_cpu_ms_p99": float(np.percentile(cpu, 99)),
        "wall_s": wall_s, "matched": float(len(errors.stamps_ns)),
    }


def _mean_over_seeds(rows: list[dict[str, float]]) -> dict[str, float]:
    out: dict[str, float] = {}
    for key in rows[0]:
        values = np.array([r[key] for r in rows])
        finite = values[np.isfinite(values)]  # NaN: e.g. no flips in a run without flips
        out[key] = float(finite.mean()) if finite.size else float("nan")
        if key in ("max_m", "max_error_1s_window_m", "max_during_flips_m", "update_ms_p99",
                   "update_cpu_ms_p99"):
            out[key + "_worst"] = float(finite.max()) if finite.size else float("nan")
    return out


def accuracy(base: EstimatorConfig, seeds: Sequence[int], duration_s: float,
             variants: dict[str, tuple[str, dict[str, Any]]],
             flip_length_s: float, styles: Sequence[FlipStyle] = tuple(FlipStyle)
             ) -> dict[str, Any]:
    """Score every variant on each flip style: means over seeds, and the worst seed."""
    results: dict[str, Any] = {}
    for style in styles:
        runs = [make_run(base.layout, base.camera, base.rig,
                         SyntheticConfig(duration_s=duration_s, seed=seed, flips=style,
                                         flip_length_s=flip_length_s)) for seed in seeds]
        per_variant = {}
        for label, (name, overrides) in variants.items():
            config = replace(base, **overrides)
            per_variant[label] = _mean_over_seeds([_score(name, config, r) for r in runs])
            print(f"  {style.value:6s} {label:28s} rmse {per_variant[label]['rmse_m']:.4f} m "
                  f"max {per_variant[label]['max_m']:.4f} m "
                  f"cpu med {per_variant[label]['update_cpu_ms_median']:.2f} ms", file=sys.stderr)
        results[style.value] = per_variant
    return results


def long_run(base: EstimatorConfig, minutes: float, seed: int) -> dict[str, Any]:
    """Run fg (corners, online) over a long run: update-time growth and peak RSS."""
    run = make_run(base.layout, base.camera, base.rig,
                   SyntheticConfig(duration_s=minutes * 60.0, seed=seed, flips=FlipStyle.SWAP))
    rss_before_mb = peak_rss_mb()
    out: dict[str, Any] = {"minutes": minutes, "frames": len(run.frames),
                           "rss_after_generation_mb": rss_before_mb}
    long_variants: tuple[tuple[str, dict[str, Any]], ...] = (
        ("fg-corners", {}), ("fg-pose", {"tag_factor": TagFactorKind.POSE}))
    for label, overrides in long_variants:
        config = replace(base, **overrides)
        estimator = make_estimator("fg", config)
        errors = score_against_truth(feed_run(estimator, run), run, skip_s=1.0)
        out[label] = {"rmse_m": errors.rmse_m(), "max_m": errors.max_m(),
                      "peak_rss_mb": peak_rss_mb()}
        for clock, ms in (("wall", estimator.history.update_ms()),
                          ("cpu", estimator.history.update_cpu_ms())):
            # First and last quarter (keys keep their 5-min names from 20 min runs).
            quarter = max(1, len(ms) // 4)
            first, last = ms[:quarter], ms[-quarter:]
            out[label][clock] = {
                "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
                "max_ms": float(np.max(ms)),
                "median_growth_last5_over_first5": float(np.median(last) / np.median(first)),
                "p99_growth_last5_over_first5": float(np.percentile(last, 99)
                                                      / np.percentile(first, 99)),
            }
        print(f"  long {label}: {out[label]}", file=sys.stderr)
    return out


def tagslam(examples: Sequence[str] = ("test_16", "test_17")) -> dict[str, Any]:
    """Camera-only fg on tagslam_test, scored against TagSLAM's estimate (not truth).

    Held out in time: unknown tags are surveyed from the first half of the recording only
    (anchored on TagSLAM's configured fixed tags, tagslam.yaml); fg then runs over the
    whole recording on that map and is scored on the second half only, which the survey
    never saw. No alignment.
    """
    from slam.mapping import MappingConfig, survey_tags
    from tools.bench.tagslam_data import camera_only_fg, errors_vs_reference, load_recording

    root = Path(__file__).resolve().parents[3] / "shared" / "realdata" / "tagslam_test"
    out: dict[str, Any] = {}
    for example in examples:
        if not (root / example).exists():
            continue
        recording = load_recording(root / example)
        frames = recording.frames
        split_ns = (frames[0][0] + frames[-1][0]) // 2
        first_half = [f for f in frames if f[0] <= split_ns]
        start = time.perf_counter()
        survey = survey_tags(first_half, recording.layout, recording.camera,
                             MappingConfig(max_frames=None))
        ref = {int(s): recording.reference.pose(i)
               for i, s in enumerate(recording.reference.stamps_ns)}
        survey_errors = np.array([
            np.linalg.norm(T.compose(recording.T_rig_cam.inverse()).translation()
                           - ref[s].translation()) for s, T in survey.T_map_cam.items()
            if s in ref])
        second = recording.reference.stamps_ns > split_ns
        held_out = Trajectory(recording.reference.stamps_ns[second],
                              recording.reference.positions_xyz[second],
                              recording.reference.orientations_quat_xyzw[second])
        row: dict[str, Any] = {
            "survey_s": time.perf_counter() - start, "surveyed": list(survey.surveyed_ids),
            "survey_frames": len(first_half), "frames": len(frames),
            "survey_rms_px": survey.rms_px,
            "survey_camera_rmse_m": float(np.sqrt(np.mean(survey_errors**2)))
            if survey_errors.size else float("nan")}
        for mode in (Mode.ONLINE, Mode.SMOOTHER):
            estimator = camera_only_fg(recording, survey.layout, mode)
            errors = errors_vs_reference(estimator.finish(), held_out)
            row[mode.value] = {"rmse_m": float(np.sqrt(np.mean(errors**2))),
                               "max_m": float(errors.max()), "matched": len(errors),
                               "update_cpu_ms_median":
                                   float(np.median(estimator.history.update_cpu_ms()))}
        out[example] = row
        print(f"  tagslam {example}: {row}", file=sys.stderr)
    return out


BENCH_VARIANTS = ("fg-corners", "fg-pose", "fg-corners-smoother", "ekf", "pnp")
"""The estimators `run` scores (the others are ablations: `--choices`)."""

KERNEL_CHOICES = tuple(f"pose-{k.value}" for k in RobustKernel)
"""Robust kernels on the pose path: the one ablation `run` reports."""


def _base() -> EstimatorConfig:
    return EstimatorConfig(layout=load_tag_layout(POOL / "world.yaml"),
                           camera=CameraModel(load_camera_info(POOL / "camera.yaml")),
                           rig=load_rig(POOL / "boat.yaml"))


def run(quick: bool = False) -> dict[str, Any]:
    """Run the slam benchmark on benchmark seeds (what `berth bench all` collects).

    Full: 5 seeds x 30 s x three flip styles for the estimators in `BENCH_VARIANTS`, the
    pose-path kernels on 2 seeds (alvar-style jumps), a 5 min update-time run, and
    tagslam_test held out in time. Quick: 1 seed, 8 s, a 1 min long run, no tagslam.
    """
    seeds = list(benchmark_seeds(1 if quick else 5))
    duration_s = 8.0 if quick else 30.0
    flip_length_s = 1.5
    base = _base()
    loadavg_before = list(os.getloadavg())
    result: dict[str, Any] = {"seeds": seeds, "duration_s": duration_s,
                              "flip_length_s": flip_length_s}
    result["accuracy"] = accuracy(base, seeds, duration_s,
                                  {k: VARIANTS[k] for k in BENCH_VARIANTS}, flip_length_s)
    kernels = {k: ("fg", CHOICES[k]) for k in KERNEL_CHOICES}
    result["kernels"] = accuracy(base, seeds[:2], duration_s, kernels, flip_length_s,
                                 styles=(FlipStyle.ALVAR,))
    result["long_run"] = long_run(base, 1.0 if quick else 5.0, seed=seeds[0])
    result["tagslam"] = {} if quick else tagslam()
    result["loadavg_before"] = loadavg_before
    result["loadavg_after"] = list(os.getloadavg())
    return result


def _mm(value: float) -> str:
    return f"{1000.0 * value:.1f}"


def render(result: dict[str, Any]) -> str:
    """Return the markdown section for a `run` result."""
    seeds = result["seeds"]
    lines = [
        "## slam: estimators on synthetic runs (benchmark seeds)",
        "",
        f"`berth bench slam` — seeds {', '.join(map(str, seeds))} (benchmark seeds), "
        f"{result['duration_s']:g} s runs, flip episodes of {result['flip_length_s']:g} s "
        f"every 6 s; load average {result['loadavg_before'][0]:.2f} -> "
        f"{result['loadavg_after'][0]:.2f}. RMSE is the mean over seeds; max is the worst "
        "seed's. CPU ms per update, median (mean over seeds).",
        "",
        "| flips | estimator | RMSE mm | max mm (worst seed) | worst 1 s mm (worst seed) |"
        " CPU ms / update |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for style, per_variant in result["accuracy"].items():
        for label, row in per_variant.items():
            lines.append(f"| {style} | {label} | {_mm(row['rmse_m'])} | "
                         f"{_mm(row['max_m_worst'])} | "
                         f"{_mm(row['max_error_1s_window_m_worst'])} | "
                         f"{row['update_cpu_ms_median']:.2f} |")
    kernels = result["kernels"].get(FlipStyle.ALVAR.value, {})
    if kernels:
        lines += ["", f"Robust kernels on the pose path, alvar-style jumps, seeds "
                  f"{', '.join(map(str, seeds[:2]))}: max error (worst seed) "
                  + ", ".join(f"{k.removeprefix('pose-')} {_mm(v['max_m_worst'])} mm"
                              for k, v in kernels.items()) + "."]
    long = result["long_run"]
    if long:
        c = long["fg-corners"]["cpu"]
        lines += ["", f"Update time over a {long['minutes']:g} min synthetic run (fg corners, "
                  f"CPU): median {c['median_ms']:.2f} ms, p99 {c['p99_ms']:.2f} ms; last "
                  f"quarter / first quarter: {c['median_growth_last5_over_first5']:.2f} "
                  f"median, {c['p99_growth_last5_over_first5']:.2f} p99. Peak RSS "
                  f"{long['fg-corners']['peak_rss_mb']:.0f} MB (the generated run included)."]
    tagslam_rows = result.get("tagslam") or {}
    if tagslam_rows:
        lines += ["", "### tagslam_test (real data, camera-only)", "",
                  "The reference is TagSLAM's own estimate (reference.bag), not truth. Unknown "
                  "tags are surveyed from the **first half** of each recording only, anchored "
                  "on the fixed tags TagSLAM's tagslam.yaml gives; fg then runs over the whole "
                  "recording on that map and is scored on the **second half** only. No "
                  "alignment.", "",
                  "| recording | survey frames / all | online RMSE / max mm | smoother RMSE / "
                  "max mm | scored poses |", "| --- | --- | --- | --- | --- |"]
        for name, row in tagslam_rows.items():
            on, sm = row["online"], row["smoother"]
            lines.append(f"| {name} | {row['survey_frames']} / {row['frames']} | "
                         f"{_mm(on['rmse_m'])} / {_mm(on['max_m'])} | "
                         f"{_mm(sm['rmse_m'])} / {_mm(sm['max_m'])} | {on['matched']} |")
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    parser = argparse.ArgumentParser(prog="python -m tools.bench.slam", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--quick", action="store_true", help="1 seed, short runs")
    parser.add_argument("--choices", action="store_true",
                        help="the design-choice ablations (development seeds 100-101) instead")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark (or the ablations) and print the results."""
    args = build_parser().parse_args(argv)
    if args.choices:
        # Ablations guide development, so they run on development seeds.
        choices = {k: ("fg", v) for k, v in CHOICES.items()}
        result: dict[str, Any] = {"seeds": [100, 101], "choices": accuracy(
            _base(), [100, 101], 30.0, choices, 1.5)}
    else:
        result = run(quick=args.quick)
    print(json.dumps(result) if args.json else render(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
