"""`berth vehicle-sim`: an ArduRover-like boat over real MAVLink, with a fast camera."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from tools.cli.args import BerthParser, check_out_path, count, number

EXAMPLE = """\
examples:
  berth vehicle-sim --listen udp:127.0.0.1:14550
  berth vehicle-sim --listen tcp:127.0.0.1:5760 --preset berth --start 1.5,0.3,3.14
  berth vehicle-sim --listen udp:127.0.0.1:14550 --fault camera-stall@10:2 --max-duration 60

The vehicle never arms itself: arm it as a person would (a GCS, or
`mavproxy.py --master udpout:127.0.0.1:14550` then `arm throttle`). The camera channel is
UDP on the listen host, port --camera-port (default: the MAVLink port + 1); point
`berth live --source sim:HOST:PORT` at it. --preset berth sets the parameters
`berth live --print-params` lists (a configured boat); without it ArduRover's defaults.
Faults KIND@START:DURATION (s after the first command while armed): camera-stall,
camera-blind, imu-stop, link-loss.
"""


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of `berth vehicle-sim`."""
    parser = BerthParser(
        prog="berth vehicle-sim", description=__doc__, epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--listen", default="udp:127.0.0.1:14550",
                        help="endpoint to listen on: udp:HOST:PORT or tcp:HOST:PORT")
    parser.add_argument("--camera-port",
                        type=count("--camera-port", maximum=65535), help="camera channel UDP port")
    parser.add_argument("--world", type=Path, help="world.yaml (default datasets/pool)")
    parser.add_argument("--boat", type=Path, help="boat.yaml (default datasets/pool)")
    parser.add_argument("--camera", type=Path, help="camera.yaml (default datasets/pool)")
    parser.add_argument("--start", default="1.5,0.0,3.14159", metavar="X,Y,HEADING",
                        help="base_link start pose, m, m, rad (default 1.5,0,pi)")
    parser.add_argument("--camera-rate",
                        type=number("--camera-rate", maximum=1000.0),
                        default=15.0, help="frames/s (15)")
    parser.add_argument("--noise-px",
                        type=number("--noise-px", strict=False, maximum=1000.0),
                        default=0.5, help="corner noise, px")
    parser.add_argument("--preset", choices=["ardurover", "berth"], default="ardurover",
                        help="starting parameters (default ArduRover's)")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="set a parameter (repeatable)")
    parser.add_argument("--signing-key", type=Path, help="MAVLink2 key file (mode 0600)")
    parser.add_argument("--allow-unsigned", action="store_true",
                        help="accept unsigned messages while signing")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND@START:DUR",
                        help="inject a fault (repeatable)")
    parser.add_argument("--clock-drift-ppm",
                        type=number("--clock-drift-ppm", minimum=-1e5, strict=False, maximum=1e5),
                        default=0.0,
                        help="autopilot clock rate error, ppm")
    parser.add_argument("--max-duration",
                        type=number("--max-duration", maximum=1e7), default=60.0, metavar="S",
                        help="stop after S seconds (default 60)")
    parser.add_argument("--no-rc-receiver", action="store_true",
                        help="no RC receiver: a lapsed override keeps its value until a "
                        "failsafe (ArduPilot's behaviour; default: a transmitter at trim)")
    parser.add_argument("--seed",
                        type=count("--seed", minimum=0, maximum=2**31 - 1),
                        default=0, help="noise seed")
    parser.add_argument("--truth", type=Path, metavar="FILE.tum",
                        help="write base_link truth at each camera frame's stamp (TUM)")
    parser.add_argument("--json", action="store_true", help="print a summary object at exit")
    return parser


def main(argv: Sequence[str]) -> int:
    """Run `berth vehicle-sim`."""
    args = build_parser().parse_args(argv)
    if args.truth is not None:
        check_out_path(args.truth, is_dir=False, flag="--truth")
    import numpy as np

    from control.boat import load_boat
    from control.contact import walls_from_world
    from planning.world import default_dataset_dir, load_world
    from tags.camera import CameraModel
    from tags.camera_yaml import load_camera_info
    from tools.cli.dock_sim import parse_start
    from tools.errors import ToolError
    from tools.live.params import BERTH_PARAMETERS
    from tools.vehicle.autopilot import FAULT_KINDS, Fault, VehicleSim, VehicleSimConfig
    from tools.vehicle.camera import FastCamera

    data = default_dataset_dir()
    world = load_world(args.world or data / "world.yaml")
    boat = load_boat(args.boat or data / "boat.yaml")
    camera = CameraModel(load_camera_info(args.camera or data / "camera.yaml"))
    params: dict[str, float] = {}
    if args.preset == "berth":
        params.update({p.name: p.value for p in BERTH_PARAMETERS})
    for item in args.param:
        name, sep, value = item.partition("=")
        try:
            params[name.strip().upper()] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise ToolError(f"--param {item!r}: expected NAME=VALUE")
    faults = []
    for item in args.fault:
        kind, _, timing = item.partition("@")
        start, _, duration = timing.partition(":")
        try:
            fault = Fault(kind, float(start), float(duration))
        except ValueError:
            kind = ""
        if kind not in FAULT_KINDS:
            raise ToolError(f"--fault {item!r}: expected KIND@START:DURATION with KIND one of "
                            f"{', '.join(FAULT_KINDS)}")
        faults.append(fault)
    port = int(args.listen.rpartition(":")[2]) if args.listen[-1].isdigit() else 14550
    config = VehicleSimConfig(
        listen=args.listen, camera_port=args.camera_port or port + 1, boat=boat,
        walls=walls_from_world(world),
        fast_camera=FastCamera(camera, world.tags, boat.rig.T_base_cam, args.noise_px,
                               np.random.default_rng(args.seed + 1)),
        start_xy_heading=parse_start(args.start), camera_rate_hz=args.camera_rate,
        params=params, signing_key=None if args.signing_key is None else str(args.signing_key),
        allow_unsigned=args.allow_unsigned, faults=tuple(faults),
        max_duration_s=args.max_duration if math.isfinite(args.max_duration) else 1e9,
        clock_drift_ppm=args.clock_drift_ppm, seed=args.seed,
        truth_tum=None if args.truth is None else str(args.truth),
        rc_receiver=not args.no_rc_receiver)
    import signal

    sim = VehicleSim(config)
    # SIGTERM stops the loop cleanly (a summary is still printed).
    signal.signal(signal.SIGTERM, lambda *_: sim.stop())
    summary = sim.run()
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    return 0
