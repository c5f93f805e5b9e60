"""`berth sim`: simulate a pool run and write it as a ROS bag with truth and side files."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path

from tools.cli.args import BerthParser, check_out_path, count, number
from tools.errors import ToolError

EXAMPLE = """\
examples:
  berth sim --scenario docking --seed 7 --duration 45 --out out/dock7
  berth sim --scenario straight --k1 20 --alvar --no-images --out out/table3_k20
  berth sim --seed 11 --alvar --alvar-mode bundle --no-images --out out/jump11
  berth sim --seed 1001 --alvar --alvar-flips pnp --no-images --out out/pnp1001
  berth sim --scenario circle --format mcap --resolution 640x360 --overhead --out out/circle

writes DIR/run.bag (or run.mcap), truth.tum, world.yaml, camera.yaml, boat.yaml, sim.json,
and flips.csv (--alvar), overhead.mp4 + overhead.csv (--overhead).
"""


def _floats(text: str, count: int, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{what}: expected {count} numbers a,b,c, got {text!r}"
                                         ) from exc
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{what}: expected {count} finite numbers, got {text!r}")
    return values


def _resolution(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"resolution: expected WxH, e.g. 1280x720, got {text!r}"
                                         ) from exc
    return width, height


def build_parser() -> argparse.ArgumentParser:
    """Return the `berth sim` argument parser."""
    from tools.sim.config import AlvarMode, FlipSource, Scenario

    parser = BerthParser(
        prog="berth sim", description=__doc__, epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", choices=[s.value for s in Scenario], default="docking",
                        help="what the boat does (default docking)")
    parser.add_argument("--seed",
                        type=count("--seed", minimum=0, maximum=2**31 - 1),
                        default=0, help="run seed (default 0)")
    parser.add_argument("--duration",
                        type=number("--duration", maximum=86400.0),
                        default=40.0, help="run length, s")
    parser.add_argument("--fps",
                        type=number("--fps", maximum=1000.0), default=15.0, help="camera rate, Hz")
    parser.add_argument("--resolution", type=_resolution, default=(1280, 720),
                        help="camera image size WxH (default 1280x720)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--alvar", action="store_true",
                        help="write ar_track_alvar /ar_pose_marker with flips (flips.csv)")
    parser.add_argument("--alvar-mode", choices=[m.value for m in AlvarMode],
                        default=AlvarMode.INDEPENDENT.value,
                        help="independent: single tags flip on their own (default); bundle: "
                             "the whole camera pose jumps, every tag consistent with it")
    parser.add_argument("--alvar-flips", choices=[f.value for f in FlipSource],
                        default=FlipSource.MIRROR.value,
                        help="mirror: the mirrored IPPE branch in drawn regions (default); "
                             "pnp: OpenCV iterative PnP on noisy corners, flips where the "
                             "noise makes them")
    parser.add_argument("--no-images", action="store_true", help="do not render images")
    parser.add_argument("--format", choices=["ros1", "mcap"], default="ros1",
                        help="bag format (default ros1)")
    parser.add_argument("--overhead", action="store_true",
                        help="also write the overhead drone video (overhead.mp4)")
    parser.add_argument("--overhead-hard", action="store_true",
                        help="hard overhead footage: dock roof, gust blur, cloud shadows, "
                             "JPEG q40 blocking, a 10 deg tilted camera, a 30 ms rolling "
                             "shutter (implies --overhead; writes overhead_camera.yaml)")
    parser.add_argument("--k1", type=float, help="K1 of the path-following controller")
    parser.add_argument("--gains", type=lambda t: _floats(t, 3, "gains"),
                        help="K1,K2,K3 of the path-following controller")
    parser.add_argument("--start", type=lambda t: _floats(t, 3, "start"),
                        help="start pose X,Y,HEADING (m, m, rad)")
    parser.add_argument("--dataset", type=Path, help="folder with world/camera/boat.yaml")
    parser.add_argument("--jpeg-quality",
                        type=count("--jpeg-quality", maximum=100),
                        default=80, help="JPEG quality 1-100")
    parser.add_argument("--workers", type=count("--workers", maximum=256), default=1,
                        help="render processes (same pixels for any count; default 1)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth sim`; return the exit code."""
    args = build_parser().parse_args(argv)
    check_out_path(args.out, is_dir=True)
    from tools.bags.msgdefs import BagFormat
    from tools.sim.config import AlvarMode, FlipSource, Scenario, SimConfig
    from tools.sim.overhead import OverheadSettings, hard_footage
    from tools.sim.run import run_simulation
    from tools.sim.world import TABLE3_K2_K3

    scenario = Scenario(args.scenario)
    gains = args.gains
    if args.k1 is not None:
        if scenario is Scenario.CIRCLE:
            raise ToolError("--k1 needs a closed-loop scenario (docking or straight)")
        rest = gains[1:] if gains else TABLE3_K2_K3
        gains = (args.k1, *rest)
    config = SimConfig(
        scenario=scenario, seed=args.seed, duration_s=args.duration, fps=args.fps,
        resolution=args.resolution, alvar=args.alvar,
        alvar_mode=AlvarMode(args.alvar_mode), alvar_flips=FlipSource(args.alvar_flips),
        images=not args.no_images,
        bag_format=BagFormat(args.format), overhead=args.overhead or args.overhead_hard,
        overhead_settings=(hard_footage(OverheadSettings()) if args.overhead_hard
                           else OverheadSettings()),
        gains=gains,
        start_xy_heading=args.start, dataset_dir=args.dataset,
        jpeg_quality=args.jpeg_quality, workers=args.workers, progress=True)
    summary = run_simulation(config, args.out)
    if args.json:
        print(json.dumps(summary.to_dict()))
    else:
        docked = f"docked at {summary.docked_at_s:.1f} s" if summary.docked else "not docked"
        print(f"wrote {summary.bag_path} ({summary.bag_bytes / 1e6:.1f} MB): "
              f"{sum(summary.counts.values())} messages, {docked}, {summary.flips} flips")
    return 0
