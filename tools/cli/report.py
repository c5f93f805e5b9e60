"""`berth report`: one self-contained HTML page comparing replay runs with ground truth."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from tools.cli.args import BerthParser, check_out_path

EXAMPLE = """\
examples:
  berth report out/demo/fg out/demo/ekf out/demo/pnp --out out/demo/report.html
  berth report out/run --json

each DIR is a `berth replay --out` folder: estimate.tum, metrics.json, truth.tum and
health.csv (see tools/report/rundir.py). The PNGs are written beside the HTML.
"""


def build_parser() -> argparse.ArgumentParser:
    """Return the `berth report` argument parser."""
    parser = BerthParser(
        prog="berth report", description=__doc__, epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dirs", type=Path, nargs="+", metavar="DIR",
                        help="replay output folders, shown side by side in this order")
    parser.add_argument("--out", type=Path, default=Path("report.html"),
                        help="HTML file to write (default report.html)")
    parser.add_argument("--json", action="store_true",
                        help="print the table values as one JSON object")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth report`; return the exit code."""
    args = build_parser().parse_args(argv)
    check_out_path(args.out, is_dir=False, inputs=args.run_dirs)
    from tools.report import score_runs, write_report

    runs = score_runs(args.run_dirs)
    page = write_report(runs, args.out)
    if args.json:
        summary = {"report": str(page), "runs": [
            {"dir": str(r.run.path), "label": r.label, "estimator": r.run.estimator,
             "matched_poses": 0 if r.evaluation is None else r.evaluation.matched_poses,
             "ape_translation_m": None if r.evaluation is None
             else r.evaluation.ape.translation.as_dict(),
             "max_error_1s_window_m": None if r.evaluation is None
             else r.evaluation.max_error_1s_window_m,
             "notes": list(r.notes)} for r in runs]}
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
        return 0
    width = max(len(r.label) for r in runs)
    sys.stdout.write(f"{'run':<{width}}  {'RMS cm':>8}  {'max cm':>8}  {'worst 1 s cm':>12}\n")
    for r in runs:
        if r.evaluation is None:
            sys.stdout.write(f"{r.label:<{width}}  {'no truth':>8}\n")
            continue
        ape = r.evaluation.ape.translation
        sys.stdout.write(f"{r.label:<{width}}  {ape.rmse * 100:>8.2f}  {ape.max * 100:>8.2f}  "
                         f"{r.evaluation.max_error_1s_window_m * 100:>12.2f}\n")
    sys.stdout.write(f"wrote {page}\n")
    return 0
