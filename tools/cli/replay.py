"""`berth replay`: stream bags through detection and an estimator; score and write results."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tools.cli.args import BerthParser, check_out_path, number

EXAMPLE = """\
examples:
  berth replay datasets/pool_docking/run.bag --out out/replay
  berth replay run.bag --estimator ekf --mode online --truth truth.tum --json
  berth replay run.bag --estimator fg,ekf,pnp --out out/compare   # one folder each
  berth replay tag_detections.bag --camera cameras.yaml --world world.yaml --no-imu
      --platform free                              # (one line) a hand-held camera
  berth replay out/replay/estimate.mcap --detections precomputed --camera camera.yaml
  berth replay test2.bag --estimator ekf,fg --fuse imu,odom --platform free --json
      # IMU + wheel odometry, no tags: map is the start pose, attitude from the IMU

Files default to world.yaml / camera.yaml / boat.yaml beside the bag, then datasets/pool
(the camera to the bag's CameraInfo first). The truth defaults to truth.tum beside the
bag, then the bag's geometry_msgs/PoseStamped truth topic. Writes DIR/estimate.tum,
DIR/metrics.json, DIR/truth.tum, DIR/health.csv and DIR/estimate.mcap (Foxglove).

Interrupted (Ctrl-C or SIGTERM): the part that ran is scored and written, metrics.json
says "interrupted": true, and the exit code is 130 (SIGINT) or 143 (SIGTERM); a second
signal stops at once. estimate.tum and health.csv are streamed as the run goes, so even
a kill -9 leaves them readable up to the last frame processed (estimate.mcap is only
written on a clean or interrupted finish).

Bad input: a camera with fx or fy <= 0 or non-finite, a --truth-topic the bag lacks, a
tag size <= 0, an --out that is a file, unwritable or the bag's own folder, and an IMU
with 5 unusable samples in a row (NaN, beyond 1000 m/s^2 or 100 rad/s, stamps running
backwards) are errors. A single unusable IMU sample (or image, fix, detection) is
skipped and counted in metrics.json `skipped` (e.g. "nan:/imu/data": 2) with a warning.
"""


def _topic_override(text: str) -> tuple[str, str]:
    kind, sep, topic = text.partition("=")
    if not sep or not topic.startswith("/"):
        raise argparse.ArgumentTypeError(
            f"expected KIND=/topic, e.g. imu=/mavros/imu/data, got {text!r}")
    return kind, topic


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of `berth replay`."""
    from slam import ESTIMATORS, Mode, Platform, RobustKernel, TagFactorKind
    from slam.alignment import Alignment
    from tools.replay.run import DetectionSource, RoiSteering

    parser = BerthParser(
        prog="berth replay", description=__doc__, epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bags", nargs="+", type=Path, metavar="BAG",
                        help="ROS1 .bag, ROS2 .mcap/.db3 or bag folder; several are merged")
    parser.add_argument("--world", type=Path, help="world.yaml (tag layout)")
    parser.add_argument("--camera", type=Path, help="camera_info YAML or Kalibr camchain")
    parser.add_argument("--boat", type=Path, help="boat.yaml (T_base_cam, IMU noise)")
    parser.add_argument("--estimator", default="fg",
                        help=f"one or a comma list of {', '.join(ESTIMATORS)} (default fg)")
    parser.add_argument("--mode", choices=[m.value for m in Mode], default="online",
                        help="online: causal, what the boat runs; smoother: best full run")
    parser.add_argument("--tag-factor", choices=[k.value for k in TagFactorKind],
                        default="corners", help="fg tag factors (default corners)")
    parser.add_argument("--kernel", choices=[k.value for k in RobustKernel], default="cauchy",
                        help="robust kernel on tag factors (default cauchy)")
    parser.add_argument("--no-imu", action="store_true", help="camera-only estimation")
    parser.add_argument("--fuse", metavar="LIST",
                        help="comma list of tags, imu, odom, gps (default: all the bag has); "
                        "without tags, map starts at the first pose (or GPS fix)")
    parser.add_argument("--platform", choices=[p.value for p in Platform],
                        help="motion prior: water (boat, surface prior at boat.yaml's "
                        "base_height_m), ground (planar wheeled rig), free (6-DOF, "
                        "hand-held); default boat.yaml's platform, else water")
    parser.add_argument("--detections", choices=[d.value for d in DetectionSource],
                        default="auto",
                        help="auto (default): detect in the images if the bag has them, "
                        "else use its apriltag_msgs / ar_track_alvar detections")
    parser.add_argument("--truth", type=Path, metavar="FILE.tum", help="reference trajectory")
    parser.add_argument("--truth-topic", help="reference pose topic in the bag")
    parser.add_argument("--topic", type=_topic_override, action="append", default=[],
                        metavar="KIND=/topic",
                        help="choose a topic: image, camera_info, imu, gps, truth, tags, odom")
    parser.add_argument("--align", choices=[a.value for a in Alignment], default="none",
                        help="alignment before scoring (default none: tags define the map)")
    parser.add_argument("--fuse-truth-segments",
                        type=number("--fuse-truth-segments", maximum=1e7), metavar="S",
                        help="fuse truth in alternating S-second segments, score the others")
    parser.add_argument("--corner-offset",
                        type=number("--corner-offset", strict=False, maximum=10.0),
                        default=0.5, metavar="PX",
                        help="pixel-centre offset of precomputed apriltag_msgs corners: 0.5 "
                        "(default) for apriltag_ros / AprilRobotics detectors and berth's "
                        "own estimate.mcap, 0 for detectors in OpenCV's convention")
    parser.add_argument("--stamps", choices=["header", "bag"], default="header",
                        help="order records by header stamps (default) or by the time the "
                        "bag recorded them; header and bag time more than 1 s apart are "
                        "warned about and counted in metrics.json (stamp_skew_over_1s)")
    parser.add_argument("--roi", choices=[r.value for r in RoiSteering], default="own",
                        help="with several estimators: own (default) steers each one's ROI "
                        "detection by its own prediction (one detection per estimator); "
                        "none detects once per frame, unsteered, for all")
    parser.add_argument("--max-duration", type=number("--max-duration", maximum=1e7), metavar="S",
                        help="stop after S seconds of bag")
    parser.add_argument("--no-mcap", action="store_true", help="skip estimate.mcap")
    parser.add_argument("--out", type=Path, metavar="DIR", help="output directory")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def _summary_line(metrics: dict[str, Any]) -> str:
    ape = metrics.get("ape_translation_m")
    score = (f"APE rmse {ape['rmse'] * 100:.2f} cm, max {ape['max'] * 100:.2f} cm, "
             f"worst 1 s {metrics['max_error_1s_window_m'] * 100:.2f} cm"
             if ape else "no truth to score against")
    update = metrics["update_ms"]
    return (f"{metrics['estimator']:>4} ({metrics['mode']}): {metrics['frames']} frames, "
            f"{metrics['tag_observations']} tags ({metrics['observations_rejected']} rejected); "
            f"{score}; update median {update['median']:.2f} ms p99 {update['p99']:.2f} ms; "
            f"{metrics['realtime_factor']:.1f}x realtime")


def main(argv: Sequence[str]) -> int:
    """Run `berth replay`."""
    args = build_parser().parse_args(argv)
    if args.out is not None:
        check_out_path(args.out, is_dir=True, inputs=args.bags)
    from slam import ESTIMATORS, Mode, Platform, RobustKernel, TagFactorKind
    from slam.alignment import Alignment
    from tools.bags import StampSource
    from tools.errors import ToolError
    from tools.replay.aiding import parse_fuse
    from tools.replay.run import DetectionSource, ReplayConfig, RoiSteering, replay

    names = tuple(n.strip() for n in args.estimator.split(",") if n.strip())
    unknown = [n for n in names if n not in ESTIMATORS]
    if unknown or not names:
        raise ToolError(f"unknown estimator {', '.join(unknown) or '(none)'}; "
                        f"choose from {', '.join(ESTIMATORS)}")
    config = ReplayConfig(
        bags=tuple(args.bags), out_dir=args.out, estimators=names, world=args.world,
        camera=args.camera, boat=args.boat, mode=Mode(args.mode),
        tag_factor=TagFactorKind(args.tag_factor), robust_kernel=RobustKernel(args.kernel),
        use_imu=not args.no_imu,
        platform=Platform(args.platform) if args.platform else None,
        detections=DetectionSource(args.detections),
        truth_tum=args.truth, truth_topic=args.truth_topic, topics=dict(args.topic),
        alignment=Alignment(args.align), fuse_truth_segments_s=args.fuse_truth_segments,
        corner_offset_px=args.corner_offset, stamps=StampSource(args.stamps),
        roi=RoiSteering(args.roi), max_duration_s=args.max_duration,
        write_mcap=not args.no_mcap, progress=not args.json, fuse=parse_fuse(args.fuse))
    from tools.stop import stop_on_signals

    with stop_on_signals() as stop:
        try:
            result = replay(config, stop)
        except ToolError:
            if stop.signum is None:
                raise
            # Stopped before any estimator had a pose: nothing to keep, but no error.
            sys.stderr.write("berth: interrupted before the first pose; nothing written\n")
            return stop.exit_code
    if args.json:
        payload: dict[str, Any] = (result.runs[0].metrics if len(result.runs) == 1 else
                                   {run.name: run.metrics for run in result.runs})
        json.dump(payload, sys.stdout, default=str)
        sys.stdout.write("\n")
    else:
        for run in result.runs:
            print(_summary_line(run.metrics))
            if run.out_dir is not None:
                print(f"      wrote {run.out_dir}/estimate.tum, metrics.json, health.csv")
    if result.interrupted:
        sys.stderr.write(f"berth: interrupted after {result.duration_s:.1f} s of bag; "
                         "wrote the part that ran (metrics.json \"interrupted\": true)\n")
    return stop.exit_code
