"""`berth tune`: search docking-controller gains over fixed Monte Carlo starts (Optuna).

Writes OUT/results.jsonl (every run, streamed; a rerun resumes), OUT/tune.json (every
row and the Pareto front), OUT/tune.csv and OUT/index.html (the front plotted beside the
thesis's gains and berth's defaults).
"""

from __future__ import annotations

import argparse
import base64
import csv
import io
import json
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tools.cli.args import BerthParser, check_out_path
from tools.cli.sweep import add_executor_options, check_executor_options

EXAMPLE = """examples:
  berth tune datasets/sweeps/tune_small.yaml --jobs 2 --out out/tune
  berth tune job.yaml --executor ray --address ray://head:10001 --json

Optuna proposes the gains (pip install 'berth[tune]'); the runs go through the same
executors as `berth sweep`. Starts with seeds < 1000 are development starts: tune on
them, then score the chosen gains with `berth dock-mc --seed 1000` or later.
"""


def build_parser() -> argparse.ArgumentParser:
    """Return the tune argument parser."""
    parser = BerthParser(
        prog="berth tune", description=__doc__.splitlines()[0], epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("job", type=Path, metavar="JOB.yaml", help="the tune job (kind: tune)")
    add_executor_options(parser)
    parser.add_argument("--out", type=Path, default=Path("out/tune"), metavar="DIR")
    parser.add_argument("--json", action="store_true",
                        help="print rows, pareto, items, wall_s, executor as JSON")
    return parser


def _plot(rows: list[dict[str, Any]], front: list[str]) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for row in rows:
        if row["median_error_m"] is None:
            continue
        baseline = row["name"] in ("thesis", "dock-defaults")
        ax.scatter(row["median_error_m"] * 100, row["success_rate"] * 100,
                   marker="s" if baseline else "o",
                   color="tab:red" if row["name"] in front else "tab:gray",
                   edgecolors="black" if baseline else "none")
        if baseline:
            ax.annotate(row["name"], (row["median_error_m"] * 100, row["success_rate"] * 100),
                        textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("median final position error, cm")
    ax.set_ylabel("docked, %")
    ax.set_title("red: Pareto front; squares: baselines")
    buffer = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    return base64.b64encode(buffer.getvalue()).decode()


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth tune`."""
    args = build_parser().parse_args(argv)
    from tags.yamlio import atomic_write_text
    from tools.sweep.page import render_tune
    from tools.sweep.tune import load_tune_job, run_tune

    check_executor_options(args)
    check_out_path(args.out, is_dir=True)
    job = load_tune_job(args.job)
    bar = None
    if sys.stderr.isatty() and not args.json:
        from tqdm import tqdm

        bar = tqdm(total=len(job.starts) * (job.trials + 2), file=sys.stderr, desc="tune")
    try:
        outcome = run_tune(job, args.out, executor=args.executor, jobs=args.jobs,
                           address=args.address, progress=bar.update if bar else None)
    finally:
        if bar:
            bar.close()
    rows = [row.as_json() for row in outcome.rows]
    command = "berth tune " + shlex.join(list(argv if argv is not None else sys.argv[1:]))
    summary = {"rows": rows, "pareto": outcome.pareto, "items": outcome.items,
               "ran": outcome.ran, "skipped": outcome.skipped,
               "wall_s": round(outcome.wall_s, 3), "executor": outcome.executor,
               "estimator": job.estimator, "starts": len(job.starts),
               "interrupted": outcome.interrupted}
    atomic_write_text(args.out / "tune.json", json.dumps(summary, indent=2) + "\n")
    table = io.StringIO()
    writer = csv.writer(table)
    names = sorted(job.space)
    writer.writerow(["name", "controller", "runs", "docked", "success_rate", "median_error_m",
                     "median_time_s", *names])
    for row in rows:
        gains = row["gains"] if isinstance(row["gains"], dict) else {}
        writer.writerow([row["name"], row["controller"], row["runs"], row["docked"],
                         row["success_rate"], row["median_error_m"], row["median_time_s"],
                         *(gains.get(n, "") for n in names)])
    atomic_write_text(args.out / "tune.csv", table.getvalue())
    atomic_write_text(args.out / "index.html",
                      render_tune(rows, outcome.pareto, command, _plot(rows, outcome.pareto)))
    if args.json:
        print(json.dumps(summary))
    else:
        best = [r for r in rows if r["name"] in outcome.pareto]
        for r in best:
            error = r["median_error_m"]
            shown = "-" if error is None else f"{error * 100:.2f} cm"
            print(f"pareto: {r['name']}: docked {r['docked']}/{r['runs']}, "
                  f"median error {shown}")
        print(f"{len(rows)} rows ({outcome.ran} runs flown, {outcome.skipped} done before) in "
              f"{outcome.wall_s:.1f} s on {outcome.executor}; wrote {args.out}/index.html")
    if outcome.interrupted:
        print(f"berth: interrupted; finished runs kept in {args.out}/results.jsonl "
              f"(rerun to resume)", file=sys.stderr)
        return 130
    return 0
