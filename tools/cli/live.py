"""`berth live`: the estimator and docking on the boat, over MAVLink to ArduPilot Rover."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from tools.cli.args import BerthParser, check_out_path, count, number

EXAMPLE = """\
examples:
  berth live --print-params                  # the ArduRover parameters berth needs
  berth live --connect udp:127.0.0.1:14550 --source sim:127.0.0.1:14551 --dock \\
      --max-duration 60 --json --out out/live
  berth live --connect /dev/ttyTHS1:921600 --source v4l2:/dev/video0 --estimate-only
  berth live --connect udp:127.0.0.1:14550 --source bag:run.bag --estimate-only
  berth live --connect /dev/ttyTHS1:921600 --setup-signing --signing-key ~/.berth/key

Jetson CSI camera (GStreamer, with JetPack's OpenCV):
  berth live --connect /dev/ttyTHS1:921600 --dock --source 'gst:nvarguscamerasrc \\
      sensor-id=0 ! video/x-raw(memory:NVMM),width=1280,height=720,framerate=30/1 ! \\
      nvvidconv ! video/x-raw,format=GRAY8 ! appsink drop=true max-buffers=1'

Connections as MAVProxy takes them: udp:HOST:PORT connects to an endpoint listening
there (berth vehicle-sim, or MAVProxy's --out udpin:HOST:PORT), udpin:HOST:PORT listens,
tcp:HOST:PORT, serial:/dev/ttyX:BAUD or /dev/ttyX:BAUD. `--source sim` is the vehicle
simulator's camera on the --connect host at the MAVLink port + 1. berth speaks as system
255 (SYSID_MYGCS: ArduPilot takes RC overrides only from it) and never arms: a person
arms the boat. --thrust rc (default) overrides the two paddles in MANUAL; --thrust
guided sends GUIDED velocity + yaw-rate targets (see tools/live/outputs.py for the
trade-offs). --setup-signing gives the disarmed vehicle the --signing-key (a 0600 file)
with SETUP_SIGNING, checks it answers signed, and exits; later runs pass the same
--signing-key. With --out DIR: DIR/recording/live_NNNNN.mcap (+ .tlog) rolling segments
(`berth replay DIR/recording/*.mcap`), DIR/estimate.tum, DIR/live.json.
"""


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of `berth live`."""
    parser = BerthParser(
        prog="berth live", description=__doc__, epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--connect", default="udp:127.0.0.1:14550",
                        help="MAVLink connection (default udp:127.0.0.1:14550)")
    parser.add_argument("--source", default="sim",
                        help="sim[:HOST:PORT] | bag:PATH | video:PATH | v4l2:/dev/videoN | "
                        "gst:PIPELINE (default sim)")
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--dock", action="store_true", help="plan from here and dock")
    what.add_argument("--hold", action="store_true", help="neutral thrust under watch")
    what.add_argument("--estimate-only", action="store_true",
                      help="estimate and send ODOMETRY, command nothing (default)")
    parser.add_argument("--thrust", choices=["rc", "guided"], default="rc",
                        help="RC override in MANUAL (default) or GUIDED velocity targets")
    parser.add_argument("--controller", default="dock",
                        choices=["dock", "forward-angle", "path-following"],
                        help="docking controller (dock: the one dock-mc measures; or a thesis "
                             "law)")
    parser.add_argument("--planner", default="wavefront", choices=["apf", "grid", "wavefront"],
                        help="docking planner (wavefront)")
    parser.add_argument("--world", type=Path, help="world.yaml (default datasets/pool)")
    parser.add_argument("--camera", type=Path, help="camera.yaml (default datasets/pool)")
    parser.add_argument("--boat", type=Path, help="boat.yaml (default datasets/pool)")
    parser.add_argument("--imu", choices=["HIGHRES_IMU", "SCALED_IMU", "RAW_IMU"],
                        default="HIGHRES_IMU", help="IMU message to request")
    parser.add_argument("--imu-rate",
                        type=number("--imu-rate", maximum=1000.0),
                        default=50.0, help="IMU rate, Hz (50)")
    parser.add_argument("--signing-key", type=Path, help="MAVLink2 signing key (mode 0600)")
    parser.add_argument("--allow-unsigned", action="store_true",
                        help="accept unsigned messages while signing")
    parser.add_argument("--setup-signing", action="store_true",
                        help="provision the vehicle with --signing-key (SETUP_SIGNING, only "
                        "while disarmed) and exit")
    parser.add_argument("--no-set-mode", action="store_true",
                        help="never ask for MANUAL/GUIDED (a person sets the mode)")
    parser.add_argument("--frame-every", type=count("--frame-every", maximum=10_000), default=5,
                        help="record every Nth camera image as JPEG (5)")
    parser.add_argument("--segment-s", type=number("--segment-s", maximum=3600.0), default=1.0,
                        help="recording segment length, s (the most a crash loses)")
    parser.add_argument("--max-record-mb",
                        type=number("--max-record-mb", maximum=1e7), default=2000.0,
                        help="recording size bound, MB (oldest segments deleted)")
    parser.add_argument("--watchdog-scale",
                        type=number("--watchdog-scale", maximum=100.0), default=1.0, metavar="K",
                        help="multiply the watchdog's margins (a frame or IMU sample 40 ms "
                        "past its period, judged against another stream's clock; link "
                        "silence 0.5 s) by K (default 1, also on a loaded machine: the "
                        "jitter --json reports is what to set them from)")
    parser.add_argument("--max-duration",
                        type=number("--max-duration", maximum=1e7), default=60.0, metavar="S",
                        help="stop after S seconds (default 60)")
    parser.add_argument("--keep-going", action="store_true",
                        help="do not stop once docked")
    parser.add_argument("--print-params", action="store_true",
                        help="print the ArduRover parameters berth needs and exit")
    parser.add_argument("--out", type=Path, metavar="DIR", help="recording and outputs")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def main(argv: Sequence[str]) -> int:
    """Run `berth live`."""
    args = build_parser().parse_args(argv)
    if args.out is not None:
        inputs = [p for p in (args.world, args.camera, args.boat) if p is not None]
        check_out_path(args.out, is_dir=True, inputs=inputs)
    from tools.live.params import format_parameters

    if args.print_params:
        sys.stdout.write(format_parameters())
        return 0
    from control.mavlink import mavlink_url
    from tools.errors import ToolError

    if args.setup_signing:
        from control.mavlink import VehicleLink

        if args.signing_key is None:
            raise ToolError("--setup-signing needs --signing-key FILE (mode 0600)")
        link = VehicleLink(args.connect, allow_unsigned=args.allow_unsigned)
        try:
            done = link.provision_signing(args.signing_key)
        finally:
            link.close()
        if args.json:
            json.dump(done, sys.stdout)
            sys.stdout.write("\n")
        else:
            print(f"signing set up on system {done['vehicle_system']}: it answers signed")
        return 0
    from tools.live.recorder import RecorderLimits
    from tools.live.runner import LiveConfig, LiveMode, ThrustMode, run_live
    from tools.live.sources import check_source_uri
    from tools.live.watchdog import WatchdogLimits

    source = args.source
    if source != "sim":
        check_source_uri(source)
    if source == "sim":
        url = mavlink_url(args.connect)
        _, host, port = url.split(":")
        source = f"sim:{host}:{int(port) + 1}"
    if args.max_duration <= 0 or args.watchdog_scale <= 0:
        raise ToolError("--max-duration and --watchdog-scale must be > 0")
    mode = (LiveMode.DOCK if args.dock else LiveMode.HOLD if args.hold
            else LiveMode.ESTIMATE_ONLY)
    config = LiveConfig(
        connect=args.connect, source=source, mode=mode, thrust=ThrustMode(args.thrust),
        max_duration_s=args.max_duration, out_dir=args.out, world=args.world,
        camera=args.camera, boat=args.boat, controller=args.controller, planner=args.planner,
        imu_message=args.imu, imu_rate_hz=args.imu_rate, signing_key=args.signing_key,
        allow_unsigned=args.allow_unsigned, set_mode=not args.no_set_mode,
        stop_when_docked_s=None if args.keep_going else 1.0,
        watchdog=WatchdogLimits().scaled(args.watchdog_scale),
        recorder=RecorderLimits(segment_s=args.segment_s, frame_every=args.frame_every,
                                total_bytes=int(args.max_record_mb * 1e6)))
    result = run_live(config)
    if args.json:
        json.dump(result, sys.stdout, default=str)
        sys.stdout.write("\n")
    else:
        latency = result["latency_ms"]
        print(f"docked: {result['docked']}; final error {result['final_position_error_m']} m, "
              f"{result['final_heading_error_deg']} deg (estimated); latency median "
              f"{latency['median']:.1f} ms p99 {latency['p99']:.1f} ms; peak RSS "
              f"{result['peak_rss_mb']:.0f} MB")
    return 0
