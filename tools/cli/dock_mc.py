"""`berth dock-mc`: Monte Carlo of closed-loop docking over random starts and drifts.

Writes DIR/dock_mc.json (summary), DIR/runs.json (every run) and DIR/index.html.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from tags.errors import BerthError
from tools.cli.args import BerthParser, check_out_path, count, number
from tools.errors import ToolError

EXAMPLE = """example:
  berth dock-mc --starts 20 --seed 7 --estimator truth --out out/mc
  berth dock-mc --starts 200 --seed 1000 --estimator fg --camera fast --jobs 2 --json
"""


class DockMcError(BerthError):
    """A dock-mc option is out of range."""


def build_parser() -> argparse.ArgumentParser:
    """Return the dock-mc argument parser."""
    parser = BerthParser(
        prog="berth dock-mc", description=__doc__.splitlines()[0], epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--starts",
                        type=count("--starts", maximum=100_000),
                        default=20, help="number of runs (default 20)")
    parser.add_argument("--seed", type=count("--seed", minimum=0, maximum=2**31 - 1), default=0,
                        help="seed (< 1000 development, >= 1000 benchmark)")
    parser.add_argument("--estimator", default="fg", choices=("fg", "ekf", "pnp", "truth"))
    parser.add_argument("--camera", default="fast", choices=("fast", "render"),
                        help="camera model (only 'fast' runs in a Monte Carlo)")
    parser.add_argument("--max-drift", type=number("--max-drift", strict=False, maximum=0.5),
                        default=0.1, metavar="MPS",
                        help="largest steady drift, m/s (default 0.1)")
    parser.add_argument("--duration", type=number("--duration", maximum=3600.0), default=90.0,
                        metavar="S")
    parser.add_argument("--jobs",
                        type=count("--jobs", maximum=256), default=1, help="worker processes")
    parser.add_argument("--world", type=Path, default=None, help="world.yaml")
    parser.add_argument("--boat", type=Path, default=None, help="boat.yaml")
    parser.add_argument("--out", type=Path, default=Path("out/dock-mc"), metavar="DIR")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth dock-mc`."""
    args = build_parser().parse_args(argv)
    if args.starts < 1 or args.jobs < 1:
        raise DockMcError(f"--starts and --jobs must be >= 1, got {args.starts}, {args.jobs}")
    if args.camera != "fast":
        raise DockMcError("--camera render is for single dock-sim spot checks, not Monte Carlo")
    check_out_path(args.out, is_dir=True)
    from control.boat import load_boat
    from planning.world import default_dataset_dir, load_world
    from tags.yamlio import atomic_write_text
    from tools.docking.montecarlo import McConfig, run_monte_carlo, summarize
    from tools.docking.page import plan_view_png, render_page

    dataset = default_dataset_dir()
    world = load_world(args.world or dataset / "world.yaml")
    boat = load_boat(args.boat or dataset / "boat.yaml")
    out: Path = args.out
    # Make the output folder before hours of runs, so a bad --out fails first.
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ToolError(f"cannot create the output folder {out}: {exc.strerror}") from exc
    config = McConfig(starts=args.starts, seed=args.seed, estimator=args.estimator,
                      max_drift_mps=args.max_drift, duration_s=args.duration, jobs=args.jobs)
    bar = None
    if sys.stderr.isatty() and not args.json:
        from tqdm import tqdm

        bar = tqdm(total=args.starts, file=sys.stderr, desc="dock-mc")
    runs = run_monte_carlo(config, world, boat, progress=bar.update if bar else None)
    if bar:
        bar.close()
    summary = summarize(config, runs)
    atomic_write_text(out / "dock_mc.json", json.dumps(summary, indent=2) + "\n")
    atomic_write_text(out / "runs.json", json.dumps(runs, indent=1) + "\n")
    command = "berth dock-mc " + shlex.join(list(argv if argv is not None else sys.argv[1:]))
    atomic_write_text(out / "index.html",
                      render_page(summary, plan_view_png(world, runs), command))
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{summary['docked']}/{summary['starts']} docked "
              f"({100 * summary['success_rate']:.1f} %) with {args.estimator} in the loop; "
              f"wrote {out}")
    return 0
