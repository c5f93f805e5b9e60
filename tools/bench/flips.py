"""fg, ekf and pnp on ar_track_alvar flips, on benchmark seeds, through `berth replay`.

For each benchmark seed a 40 s docking run is simulated (no images) four times, once per
flip source and mode: the mirrored IPPE branch in drawn regions (`mirror`, the relation
the estimator's mirror hypothesis inverts) or OpenCV's iterative PnP on noisy corners
(`pnp`, flips only where noise and the solver make them), per tag (`independent`) or per
bundle. Each run is replayed with precomputed detections through fg, ekf and pnp and
scored against the simulator's truth (APE translation: RMSE, max, worst 1 s window).
The equivalent commands for one run are printed in the section.

    berth bench flips --json            # 10 seeds x 4 runs (~5 min on 2 quiet cores)
    berth bench flips --quick           # one seed, 8 s, two runs
"""

from __future__ import annotations

import multiprocessing
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tools.bench.seeds import BENCHMARK_SEEDS

__all__ = ["ESTIMATORS", "VARIANTS", "render", "run"]

VARIANTS: tuple[tuple[str, str], ...] = (("mirror", "bundle"), ("mirror", "independent"),
                                         ("pnp", "bundle"), ("pnp", "independent"))
"""(flip source, alvar mode) of each run."""

ESTIMATORS = ("fg", "ekf", "pnp")
DURATION_S = 40.0

COMMAND = ("berth sim --scenario docking --seed N --duration {duration:g} --alvar "
           "--alvar-mode MODE --alvar-flips SOURCE --no-images --out DIR\n"
           "berth replay DIR/run.bag --detections precomputed --estimator fg,ekf,pnp --json")


def _wrong_reports(path: Path) -> dict[int, set[int]]:
    """Return stamp_ns -> ids of the reports flips.csv logs as wrong."""
    wrong: dict[int, set[int]] = {}
    for line in path.read_text().splitlines():
        if line[:1].isdigit():
            stamp, tag_id = line.split(",")[:2]
            wrong.setdefault(int(stamp), set()).add(int(tag_id))
    return wrong


def _flip_rows(path: Path) -> dict[str, int]:
    rows = [line.split(",") for line in path.read_text().splitlines() if line[:1].isdigit()]
    kinds = [row[6] if len(row) > 6 else "mirror" for row in rows]
    return {"wrong_reports": len(rows), "mirror_kind": kinds.count("mirror")}


def _one_seed(job: tuple[int, float, tuple[tuple[str, str], ...]]) -> list[dict[str, Any]]:
    """Simulate and replay every variant of one seed; return one row per variant."""
    from tools.replay.run import DetectionSource, ReplayConfig, replay
    from tools.sim.alvar import AlvarMode, FlipSource
    from tools.sim.config import SimConfig
    from tools.sim.run import run_simulation

    seed, duration_s, variants = job
    rows = []
    with tempfile.TemporaryDirectory(prefix=f"berth-flips-{seed}-") as tmp:
        for source, mode in variants:
            config = SimConfig(seed=seed, duration_s=duration_s, alvar=True,
                               alvar_mode=AlvarMode(mode), alvar_flips=FlipSource(source),
                               images=False, progress=False)
            out = Path(tmp) / f"{source}-{mode}"
            summary = run_simulation(config, out)
            result = replay(ReplayConfig(bags=(summary.bag_path,), estimators=ESTIMATORS,
                                         detections=DetectionSource.PRECOMPUTED,
                                         write_mcap=False, progress=False))
            row: dict[str, Any] = {"seed": seed, "source": source, "mode": mode,
                                   "docked": summary.docked, **_flip_rows(out / "flips.csv")}
            wrong = _wrong_reports(out / "flips.csv")
            for estimator_run in result.runs:
                m = estimator_run.metrics
                row[estimator_run.name] = {
                    "rmse_m": m["ape_translation_m"]["rmse"],
                    "max_m": m["ape_translation_m"]["max"],
                    "worst_1s_m": m["max_error_1s_window_m"],
                    "accepted": m["observations_accepted"],
                    "rejected": m["observations_rejected"]}
                if estimator_run.history is not None:
                    # Against the simulator's log: correct tags dropped, wrong ones kept.
                    reports = list(estimator_run.history)
                    row[estimator_run.name]["correct_rejected"] = sum(
                        len(set(r.rejected_tag_ids) - wrong.get(r.stamp_ns, set()))
                        for r in reports)
                    row[estimator_run.name]["flips_accepted"] = sum(
                        len(wrong.get(r.stamp_ns, set()) - set(r.rejected_tag_ids))
                        for r in reports)
            rows.append(row)
    return rows


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per variant and estimator: median and worst over seeds; fg's ratios and targets."""
    out: dict[str, Any] = {}
    for source, mode in VARIANTS:
        mine = [r for r in rows if r["source"] == source and r["mode"] == mode]
        if not mine:
            continue
        entry: dict[str, Any] = {"seeds": len(mine),
                                 "wrong_reports": sum(r["wrong_reports"] for r in mine),
                                 "mirror_kind": sum(r["mirror_kind"] for r in mine)}
        for name in ESTIMATORS:
            entry[name] = {stat: {"median": float(np.median([r[name][stat] for r in mine])),
                                  "worst": float(np.max([r[name][stat] for r in mine]))}
                           for stat in ("rmse_m", "max_m", "worst_1s_m")}
        for name in ("ekf", "pnp"):
            ratios = [r[name]["rmse_m"] / max(r["fg"]["rmse_m"], 1e-9) for r in mine]
            entry[f"{name}_over_fg_rmse"] = {"median": float(np.median(ratios)),
                                             "min": float(np.min(ratios))}
        entry["fg_correct_rejected"] = sum(r["fg"].get("correct_rejected", 0) for r in mine)
        entry["fg_flips_accepted"] = sum(r["fg"].get("flips_accepted", 0) for r in mine)
        entry["fg_rejected_le_flips_seeds"] = sum(
            r["fg"].get("correct_rejected", 0) <= r["wrong_reports"] for r in mine)
        entry["fg_within_0_8_best_seeds"] = sum(
            r["fg"]["rmse_m"] <= 0.8 * min(r["ekf"]["rmse_m"], r["pnp"]["rmse_m"]) for r in mine)
        entry["fg_meets_targets"] = sum(
            r["fg"]["rmse_m"] <= 0.02 and r["fg"]["max_m"] <= 0.08
            and r["fg"]["worst_1s_m"] <= 0.10 for r in mine)
        out[f"{source}-{mode}"] = entry
    return out


def run(quick: bool = False, seeds: Sequence[int] | None = None,
        workers: int | None = None) -> dict[str, Any]:
    """Run the flip benchmark.

    Args:
        quick: one seed, 8 s runs, bundle mode of both sources only.
        seeds: override the benchmark seeds (default `BENCHMARK_SEEDS`).
        workers: processes, one seed each at a time (default: the machine's cores, <= 2).

    Returns:
        The per-run rows, the per-variant summary, seeds, duration and load averages.
    """
    chosen = tuple(seeds) if seeds is not None else (BENCHMARK_SEEDS[:1] if quick
                                                     else BENCHMARK_SEEDS)
    duration_s = 8.0 if quick else DURATION_S
    variants = VARIANTS[::2] if quick else VARIANTS
    jobs = [(seed, duration_s, variants) for seed in chosen]
    count = workers or min(2, os.cpu_count() or 1, len(jobs))
    loadavg_before = list(os.getloadavg())
    if count <= 1:
        per_seed = [_one_seed(job) for job in jobs]
    else:
        # spawn: GTSAM and BLAS threads must not be forked mid-flight.
        with multiprocessing.get_context("spawn").Pool(count) as pool:
            per_seed = pool.map(_one_seed, jobs, chunksize=1)
    rows = [row for seed_rows in per_seed for row in seed_rows]
    return {"seeds": list(chosen), "duration_s": duration_s, "workers": count,
            "variants": [f"{s}-{m}" for s, m in variants], "rows": rows,
            "summary": _summary(rows), "command": COMMAND.format(duration=duration_s),
            "loadavg_before": loadavg_before, "loadavg_after": list(os.getloadavg())}


def _cm(value: float) -> str:
    return f"{100.0 * value:.1f}"


def render(result: dict[str, Any]) -> str:
    """Return the markdown section for a `run` result."""
    seeds = result["seeds"]
    lines = [
        "## Flips: fg, ekf and pnp on both flip sources (benchmark seeds)",
        "",
        f"`berth bench flips` — {len(seeds)} benchmark seeds ({seeds[0]}-{seeds[-1]}), "
        f"{result['duration_s']:g} s docking runs without images, {result['workers']} "
        f"processes; load average {result['loadavg_before'][0]:.2f} -> "
        f"{result['loadavg_after'][0]:.2f}. Each run is:",
        "",
        *["    " + line for line in result["command"].splitlines()],
        "",
        "Sources: `mirror` reports the mirrored IPPE branch inside drawn regions (the "
        "relation fg's mirror hypothesis inverts); `pnp` reports OpenCV's iterative PnP on "
        "noisy projected corners (no formula; `tools/sim/alvar_pnp.py` documents the noise). "
        "Modes: `independent` = one pose per tag, `bundle` = one camera pose for all tags. "
        "APE translation in cm, median over seeds (worst seed); wrong reports = rows of "
        "flips.csv summed over seeds, one per wrong tag sighting (bundle: every tag of a "
        "jumped report; pnp: implied camera > 10 cm or rotation > 10 deg off; 'as mirror' = "
        "nearer the mirrored branch); correct tags rejected and flips accepted count fg's "
        "tag sightings against them.",
        "",
        "| source-mode | wrong reports (as mirror) | estimator | RMSE | max | worst 1 s |"
        " x fg RMSE (median, min) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for variant, entry in result["summary"].items():
        for name in ESTIMATORS:
            e = entry[name]
            ratio = (f"{entry[f'{name}_over_fg_rmse']['median']:.1f}x, "
                     f"{entry[f'{name}_over_fg_rmse']['min']:.1f}x" if name != "fg" else
                     f"fg meets 2 / 8 / 10 cm on {entry['fg_meets_targets']} of "
                     f"{entry['seeds']}; <= 0.8x best baseline on "
                     f"{entry.get('fg_within_0_8_best_seeds', '?')}; correct tags rejected "
                     f"{entry.get('fg_correct_rejected', '?')}, flips accepted "
                     f"{entry.get('fg_flips_accepted', '?')}")
            lines.append(
                f"| {variant if name == 'fg' else ''} | "
                f"{(str(entry['wrong_reports']) + ' (' + str(entry['mirror_kind']) + ')') if name == 'fg' else ''} | "  # noqa: E501
                f"{name} | {_cm(e['rmse_m']['median'])} ({_cm(e['rmse_m']['worst'])}) | "
                f"{_cm(e['max_m']['median'])} ({_cm(e['max_m']['worst'])}) | "
                f"{_cm(e['worst_1s_m']['median'])} ({_cm(e['worst_1s_m']['worst'])}) | "
                f"{ratio} |")
    lines += ["", "Per seed, bundle jumps from the mirror source (the thesis's failure mode; "
              "re-measures the seeds 11-15 table, which used development seeds), cm, "
              "RMSE / max / worst 1 s:", "",
              "| seed | fg | ekf | pnp | ekf / fg | pnp / fg |",
              "| --- | --- | --- | --- | --- | --- |"]
    for row in result["rows"]:
        if (row["source"], row["mode"]) != ("mirror", "bundle"):
            continue
        cells = [" / ".join(_cm(row[n][s]) for s in ("rmse_m", "max_m", "worst_1s_m"))
                 for n in ESTIMATORS]
        fg_rmse = max(row["fg"]["rmse_m"], 1e-9)
        lines.append(f"| {row['seed']} | {' | '.join(cells)} | "
                     f"{row['ekf']['rmse_m'] / fg_rmse:.1f}x | "
                     f"{row['pnp']['rmse_m'] / fg_rmse:.1f}x |")
    return "\n".join(lines) + "\n"
