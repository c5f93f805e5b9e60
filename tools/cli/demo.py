"""`berth demo`: the embedded docking run replayed with fg, ekf and pnp, with a report."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from tools.cli.args import BerthParser, check_out_path

EXAMPLE = """\
example:
  berth demo           # out/demo/{images,alvar}/{fg,ekf,pnp}/ and out/demo/report.html
  berth demo --out /tmp/demo --json
"""


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of `berth demo`."""
    parser = BerthParser(
        prog="berth demo", description=__doc__, epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bag", type=Path, help="another run to use instead of the embedded one")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def main(argv: Sequence[str]) -> int:
    """Run `berth demo`."""
    args = build_parser().parse_args(argv)
    check_out_path(args.out, is_dir=True, inputs=[args.bag] if args.bag else [])
    from tools.replay.demo import run_demo, summary_table

    result = run_demo(args.out, args.bag, progress=not args.json)
    if args.json:
        payload: dict[str, object] = {
            label: {run.name: run.metrics for run in replay.runs}
            for label, replay in result.replays}
        payload["report"] = str(result.report_html)
        json.dump(payload, sys.stdout, default=str)
        sys.stdout.write("\n")
        return 0
    for label, replay in result.replays:
        print(f"berth demo ({label}): {replay.duration_s:.1f} s of docking replayed in "
              f"{replay.wall_s:.1f} s ({replay.counts.get('frames', 0)} frames)")
    print(summary_table(result.replays))
    print(f"report: {result.report_html}")
    return 0
