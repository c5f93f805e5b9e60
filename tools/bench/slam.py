"""Benchmark the estimators on synthetic runs: accuracy with and without flips, the cost
of each design choice, and update time over a long run.

    python -m tools.bench.slam --json                 # full: 5 seeds, 20 min long run
    python -m tools.bench.slam --json --quick         # 2 seeds, 3 min long run
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from slam import EstimatorConfig, Mode, RobustKernel, TagFactorKind, make_estimator
from slam.runner import feed_run, score_against_truth
from slam.synthetic import FlipStyle, SyntheticConfig, SyntheticRun, make_run
from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tags.layout import load_tag_layout
from tags.rig import load_rig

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
    "corners-shared-landmarks": {"tag_factor": TagFactorKind.CORNERS, "shared_landmarks": True},
    "corners-lag5": {"tag_factor": TagFactorKind.CORNERS, "lag_s": 5.0},
    "corners-lag2": {"tag_factor": TagFactorKind.CORNERS, "lag_s": 2.0},
    "corners-no-water-prior": {"tag_factor": TagFactorKind.CORNERS, "water_prior": False},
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
        out[key] = float(np.nanmean(values))
        if key in ("max_m", "max_error_1s_window_m", "max_during_flips_m", "update_ms_p99",
                   "update_cpu_ms_p99"):
            out[key + "_worst"] = float(np.nanmax(values))
    return out


def accuracy(base: EstimatorConfig, seeds: Sequence[int], duration_s: float,
             variants: dict[str, tuple[str, dict[str, Any]]],
             flip_length_s: float) -> dict[str, Any]:
    """Score every variant on every flip style, averaged over seeds."""
    results: dict[str, Any] = {}
    for style in FlipStyle:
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


def long_run(base: EstimatorConfig, minutes: float, seed: int = 7) -> dict[str, Any]:
    """Run fg (corners, online) over a long run: update-time growth and peak RSS."""
    run = make_run(base.layout, base.camera, base.rig,
                   SyntheticConfig(duration_s=minutes * 60.0, seed=seed, flips=FlipStyle.SWAP))
    rss_before_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    out: dict[str, Any] = {"minutes": minutes, "frames": len(run.frames),
                           "rss_after_generation_mb": rss_before_mb}
    long_variants: tuple[tuple[str, dict[str, Any]], ...] = (
        ("fg-corners", {}), ("fg-pose", {"tag_factor": TagFactorKind.POSE}))
    for label, overrides in long_variants:
        config = replace(base, **overrides)
        estimator = make_estimator("fg", config)
        errors = score_against_truth(feed_run(estimator, run), run, skip_s=1.0)
        out[label] = {"rmse_m": errors.rmse_m(), "max_m": errors.max_m(),
                      "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
        for clock, ms in (("wall", estimator.history.update_ms()),
                          ("cpu", estimator.history.update_cpu_ms())):
            n5 = 5 * 60 * 15
            first, last = ms[:n5], ms[-n5:]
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
    """Survey + camera-only fg on tagslam_test against TagSLAM's reference (no alignment)."""

    from slam.mapping import MappingConfig, survey_tags
    from tools.bench.tagslam_data import camera_only_fg, errors_vs_reference, load_recording

    root = Path(__file__).resolve().parents[3] / "shared" / "realdata" / "tagslam_test"
    out: dict[str, Any] = {}
    for example in examples:
        if not (root / example).exists():
            continue
        recording = load_recording(root / example)
        start = time.perf_counter()
        survey = survey_tags(recording.frames, recording.layout, recording.camera,
                             MappingConfig(max_frames=None))
        ref = {int(s): recording.reference.pose(i)
               for i, s in enumerate(recording.reference.stamps_ns)}
        survey_errors = np.array([
            np.linalg.norm(T.compose(recording.T_rig_cam.inverse()).translation()
                           - ref[s].translation()) for s, T in survey.T_map_cam.items()
            if s in ref])
        row: dict[str, Any] = {
            "survey_s": time.perf_counter() - start, "surveyed": list(survey.surveyed_ids),
            "survey_rms_px": survey.rms_px,
            "survey_camera_rmse_m": float(np.sqrt(np.mean(survey_errors**2)))}
        for mode in (Mode.ONLINE, Mode.SMOOTHER):
            estimator = camera_only_fg(recording, survey.layout, mode)
            errors = errors_vs_reference(estimator.finish(), recording.reference)
            row[mode.value] = {"rmse_m": float(np.sqrt(np.mean(errors**2))),
                               "max_m": float(errors.max()), "matched": len(errors),
                               "frames": len(recording.frames),
                               "update_cpu_ms_median":
                                   float(np.median(estimator.history.update_cpu_ms()))}
        out[example] = row
        print(f"  tagslam {example}: {row}", file=sys.stderr)
    return out


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    parser = argparse.ArgumentParser(prog="python -m tools.bench.slam", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--quick", action="store_true", help="2 seeds, 3 min long run")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--duration", type=float, default=30.0, help="run length, s")
    parser.add_argument("--flip-length", type=float, default=1.5, help="flip episode, s")
    parser.add_argument("--long-minutes", type=float, default=20.0)
    parser.add_argument("--skip", nargs="*", default=[],
                        choices=["accuracy", "choices", "long", "tagslam"])
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print the results."""
    args = build_parser().parse_args(argv)
    seeds = list(range(100, 100 + (2 if args.quick else args.seeds)))
    long_minutes = 3.0 if args.quick else args.long_minutes
    base = EstimatorConfig(layout=load_tag_layout(POOL / "world.yaml"),
                           camera=CameraModel(load_camera_info(POOL / "camera.yaml")),
                           rig=load_rig(POOL / "boat.yaml"))
    result: dict[str, Any] = {"seeds": seeds, "duration_s": args.duration,
                              "flip_length_s": args.flip_length}
    if "accuracy" not in args.skip:
        result["accuracy"] = accuracy(base, seeds, args.duration, VARIANTS, args.flip_length)
    if "choices" not in args.skip:
        choices = {k: ("fg", v) for k, v in CHOICES.items()}
        result["choices"] = accuracy(base, seeds[:2], args.duration, choices, args.flip_length)
    if "tagslam" not in args.skip:
        result["tagslam"] = tagslam()
    if "long" not in args.skip:
        result["long_run"] = long_run(base, long_minutes)
    text = json.dumps(result, indent=None if args.json else 2)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
