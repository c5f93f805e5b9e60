"""`berth sweep`: run a job of docking runs or bag replays on local processes or Ray.

Writes OUT/results.jsonl (one line per finished item, as it finishes; a rerun skips the
items already done) and OUT/index.html (success rate per estimator and drift or per
replay setting, error distribution, failed items).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from tools.cli.args import BerthParser, check_out_path, count

EXAMPLE = """examples:
  berth sweep datasets/sweeps/docking_small.yaml --jobs 2 --out out/sweep
  berth sweep datasets/sweeps/rescore_pool.yaml --executor ray --json
  berth sweep job.yaml --executor ray --address ray://head:10001   # a cluster

Ray is optional: pip install 'berth[cluster]'. An item that raises is retried once and
then recorded as failed with its error; Ctrl-C keeps every finished result (exit 130).
"""


def build_parser() -> argparse.ArgumentParser:
    """Return the sweep argument parser."""
    parser = BerthParser(
        prog="berth sweep", description=__doc__.splitlines()[0], epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("job", type=Path, metavar="JOB.yaml", help="the job description")
    add_executor_options(parser)
    parser.add_argument("--out", type=Path, default=Path("out/sweep"), metavar="DIR")
    parser.add_argument("--json", action="store_true",
                        help="print items, done, failed, wall_s, executor as JSON")
    return parser


def add_executor_options(parser: argparse.ArgumentParser) -> None:
    """Add --executor, --jobs and --address (`berth sweep` and `berth tune` share them)."""
    parser.add_argument("--executor", choices=("local", "ray"), default="local",
                        help="local processes (default) or Ray")
    parser.add_argument("--jobs", type=count("--jobs", maximum=256), default=1,
                        help="local worker processes (default 1: in this process)")
    parser.add_argument("--address", default=None,
                        help="Ray cluster address (default: start Ray on this machine)")


def check_executor_options(args: argparse.Namespace) -> None:
    """Refuse --jobs < 1 and --address without Ray.

    Raises:
        SweepError: naming the option.
    """
    from tools.sweep.executors import SweepError

    if args.jobs < 1:
        raise SweepError(f"--jobs must be >= 1, got {args.jobs}")
    if args.address is not None and args.executor != "ray":
        raise SweepError("--address is for --executor ray")


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth sweep`."""
    args = build_parser().parse_args(argv)
    from tools.sweep.executors import read_results, run_sweep
    from tools.sweep.job import load_job

    check_executor_options(args)
    check_out_path(args.out, is_dir=True)
    job = load_job(args.job)
    bar = None
    if sys.stderr.isatty() and not args.json:
        from tqdm import tqdm

        bar = tqdm(total=len(job.items), file=sys.stderr, desc="sweep")
    try:
        outcome = run_sweep(list(job.items), args.out, executor=args.executor, jobs=args.jobs,
                            address=args.address, progress=bar.update if bar else None)
    finally:
        if bar:
            bar.close()
    from tags.yamlio import atomic_write_text
    from tools.sweep.page import render_summary

    keys = {item["key"] for item in job.items}
    records = [r for k, r in read_results(args.out / "results.jsonl").items() if k in keys]
    command = "berth sweep " + shlex.join(list(argv if argv is not None else sys.argv[1:]))
    atomic_write_text(args.out / "index.html", render_summary(records, command))
    if args.json:
        print(json.dumps({"items": outcome.items, "done": outcome.done,
                          "failed": outcome.failed, "skipped": outcome.skipped,
                          "wall_s": round(outcome.wall_s, 3), "executor": outcome.executor,
                          "interrupted": outcome.interrupted}))
    else:
        print(f"{outcome.done}/{outcome.items} done, {outcome.failed} failed "
              f"({outcome.skipped} skipped as done before) in {outcome.wall_s:.1f} s "
              f"on {outcome.executor}; wrote {args.out}/results.jsonl, index.html")
    if outcome.interrupted:
        print(f"berth: interrupted; {outcome.done} finished results kept in "
              f"{args.out}/results.jsonl (rerun to resume)", file=sys.stderr)
        return 130
    return 0
