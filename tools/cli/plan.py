"""`berth plan`: plan a docking path from a start pose to the dock at (0, 0, pi)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

from tools.cli.args import BerthParser, check_out_path
from tools.cli.dock_sim import parse_start

EXAMPLE = """example:
  berth plan --start 1.5,1.0,3.14 --out out/path.csv --plot out/path.png
  berth plan --start 0,2.5,-1.57      # the thesis's local minimum: fails, exit 1
"""


def build_parser() -> argparse.ArgumentParser:
    """Return the plan argument parser."""
    from planning.planners import PLANNERS

    parser = BerthParser(
        prog="berth plan", description=__doc__.splitlines()[0], epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--start", required=True, type=parse_start, metavar="X,Y,HEADING",
                        help="start in map: m, m, rad")
    parser.add_argument("--world", type=Path, default=None, help="world.yaml")
    parser.add_argument("--planner", default="apf", choices=sorted(PLANNERS))
    parser.add_argument("--out", type=Path, default=None, metavar="CSV",
                        help="write the path as CSV (x_m,y_m,heading_rad)")
    parser.add_argument("--plot", type=Path, default=None, metavar="PNG")
    parser.add_argument("--json", action="store_true", help="print a JSON summary")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth plan`."""
    args = build_parser().parse_args(argv)
    if args.out is not None:
        check_out_path(args.out, is_dir=False)
    from planning.path import save_path_csv
    from planning.planners import plan_path
    from planning.world import default_dataset_dir, load_world

    world = load_world(args.world or default_dataset_dir() / "world.yaml")
    path = plan_path(world, args.start, planner=args.planner)
    if args.out is not None:
        save_path_csv(args.out, path)
    if args.plot is not None:
        from tools.cli.dock_sim import plot_run

        plot_run(args.plot, world, path, title=f"{args.planner} path from {args.start}")
    summary = {"planner": args.planner, "start": list(args.start), "samples": len(path),
               "length_m": path.length_m, "end": list(path.end_pose),
               "max_abs_curvature_1pm": float(abs(path.curvature_1pm).max()),
               "out": None if args.out is None else str(args.out)}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{args.planner}: {len(path)} samples, {path.length_m:.2f} m to the dock"
              + (f"; wrote {args.out}" if args.out else ""))
    return 0
