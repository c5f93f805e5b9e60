"""`berth extrinsics`: calibrate T_base_cam and the camera-truth time offset from truth."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tools.cli.args import BerthParser, check_out_path, count, number

if TYPE_CHECKING:
    from slam.extrinsics import CameraFix, ExtrinsicsConfig, ExtrinsicsResult
    from tags.types import Pose3

EXAMPLE = """\
examples:
  berth extrinsics datasets/pool_docking/run.bag --truth datasets/pool_docking/truth.tum
  berth extrinsics run.bag --truth drone.tum --every 3 --out boat_calibrated.yaml
  berth extrinsics run.bag --truth drone.tum --search 0 --json     # keep dt = 0

Files default to world.yaml / camera.yaml / boat.yaml beside the bag, then datasets/pool
(the camera to the bag's CameraInfo first); the truth to truth.tum beside the bag.
Time convention: t_truth = t_camera + time_offset_s. --out writes a copy of the boat.yaml
in use with T_base_cam replaced (comments are not kept).
"""


@dataclass(frozen=True)
class BagCalibration:
    """The result of calibrating against one bag, with what was read.

    Attributes:
        result: the estimate.
        T_base_cam_prior: T_base_cam of the boat.yaml in use.
        boat_path: that boat.yaml.
        frames_read: images decoded (every `every`-th of the bag).
        frames_with_pose: images where multi-tag PnP found a camera pose.
        wall_s: wall time of detection and estimation, s.
    """

    result: ExtrinsicsResult
    T_base_cam_prior: Pose3
    boat_path: Path
    frames_read: int
    frames_with_pose: int
    wall_s: float


def camera_fixes_from_bag(
    bag: Path, *, world: Path | None = None, camera: Path | None = None, every: int = 1,
    max_duration_s: float | None = None,
) -> tuple[list[CameraFix], int]:
    """Detect tags in every `every`-th image of a bag and solve multi-tag PnP on each.

    Args:
        bag: a bag with an image topic.
        world: world.yaml with the tag layout (default beside the bag, then datasets/pool).
        camera: camera YAML (default: the bag's CameraInfo, then camera.yaml beside it).
        every: use every N-th image.
        max_duration_s: stop after this many seconds of images, s.

    Returns:
        The camera poses (camera clock) and the number of images decoded.

    Raises:
        BagError, ConfigError, ToolError: one-line user errors.
    """
    from slam.extrinsics import CameraFix
    from tags.detect import TagDetector
    from tags.layout import load_tag_layout
    from tags.pose import solve_multi_tag_pnp
    from tags.types import ImageFrame
    from tools.bags import BagSource, TopicKind, decode_image
    from tools.errors import ToolError
    from tools.replay.inputs import camera_for_bag, input_file

    if every < 1:
        raise ToolError(f"--every must be at least 1 (got {every})")
    source = BagSource(bag, kinds={TopicKind.IMAGE, TopicKind.CAMERA_INFO})
    image_topic = source.topic(TopicKind.IMAGE)
    if image_topic is None:
        raise ToolError(f"{bag}: no image topic to detect tags in")
    layout = load_tag_layout(input_file(world, bag, "world.yaml"))
    model, _ = camera_for_bag(source, bag, camera)
    detector = TagDetector(model, layout)
    fixes: list[CameraFix] = []
    decoded = 0
    start_ns: int | None = None
    for index, item in enumerate(source.records(only=(TopicKind.IMAGE,))):
        if not isinstance(item.record, ImageFrame):
            continue
        start_ns = item.stamp_ns if start_ns is None else start_ns
        if max_duration_s is not None and (item.stamp_ns - start_ns) * 1e-9 > max_duration_s:
            break
        if index % every:
            continue
        image = decode_image(item.record, topic=image_topic, grayscale=True)
        decoded += 1
        observations = detector.detect(image, item.stamp_ns)
        solved = solve_multi_tag_pnp(observations, layout, model)
        if solved is not None:
            fixes.append(CameraFix(item.stamp_ns, solved[0], solved[1], len(observations)))
    return fixes, decoded


def calibrate_from_bag(
    bag: Path, truth: Path | None = None, *, world: Path | None = None,
    camera: Path | None = None, boat: Path | None = None, every: int = 1,
    max_duration_s: float | None = None, config: ExtrinsicsConfig | None = None,
) -> BagCalibration:
    """Calibrate T_base_cam and the time offset from a bag's images and a truth TUM file.

    Args:
        bag: a bag with an image topic.
        truth: TUM file of T_map_base (default truth.tum beside the bag).
        world, camera, boat: files; None looks beside the bag, then datasets/pool.
        every: use every N-th image.
        max_duration_s: use only the first seconds of images, s.
        config: estimator settings.

    Raises:
        BagError, ConfigError, TrajectoryError, EstimatorError, ToolError: user errors.
    """
    from slam.extrinsics import estimate_extrinsics
    from slam.trajectory import read_tum
    from tags.rig import load_rig
    from tools.errors import ToolError
    from tools.replay.inputs import input_file

    wall0 = time.perf_counter()
    truth_path = truth if truth is not None else (bag.parent / "truth.tum")
    if not truth_path.exists():
        raise ToolError(f"{truth_path}: truth file not found (give --truth FILE.tum)")
    reference = read_tum(truth_path)
    boat_path = input_file(boat, bag, "boat.yaml")
    rig = load_rig(boat_path)
    fixes, decoded = camera_fixes_from_bag(bag, world=world, camera=camera, every=every,
                                           max_duration_s=max_duration_s)
    result = estimate_extrinsics(fixes, reference, config)
    return BagCalibration(result, rig.T_base_cam, boat_path, decoded, len(fixes),
                          time.perf_counter() - wall0)


def _difference(estimate: Pose3, prior: Pose3) -> tuple[float, float]:
    import gtsam
    import numpy as np

    delta = prior.between(estimate)
    return (float(np.linalg.norm(delta.translation())),
            math.degrees(float(np.linalg.norm(gtsam.Rot3.Logmap(delta.rotation())))))


def write_boat_yaml(source: Path, out: Path, T_base_cam: Pose3) -> None:
    """Write a copy of a boat.yaml with the T_base_cam key replaced (atomically)."""
    from tags.rig import pose_to_yaml
    from tags.yamlio import dump_yaml, load_yaml

    data = dict(load_yaml(source))
    data["T_base_cam"] = pose_to_yaml(T_base_cam)
    dump_yaml(out, data)


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of `berth extrinsics`."""
    parser = BerthParser(
        prog="berth extrinsics", description=__doc__, epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bag", type=Path, metavar="BAG", help="bag with camera images")
    parser.add_argument("--truth", type=Path, metavar="FILE.tum",
                        help="T_map_base truth (default truth.tum beside the bag)")
    parser.add_argument("--world", type=Path, help="world.yaml (tag layout)")
    parser.add_argument("--camera", type=Path, help="camera_info YAML or Kalibr camchain")
    parser.add_argument("--boat", type=Path, help="boat.yaml in use (prior T_base_cam)")
    parser.add_argument("--every", type=count("--every", maximum=1_000_000), default=1, metavar="N",
                        help="use every N-th image (default 1)")
    parser.add_argument("--max-duration", type=number("--max-duration", maximum=1e7), metavar="S",
                        help="use only the first S seconds of images")
    parser.add_argument("--search",
                        type=number("--search", strict=False, maximum=3600.0),
                        default=0.5, metavar="S",
                        help="search the time offset over +-S seconds (default 0.5; 0: none)")
    parser.add_argument("--out", type=Path, metavar="boat.yaml",
                        help="write the boat.yaml with the calibrated T_base_cam")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def main(argv: Sequence[str]) -> int:
    """Run `berth extrinsics`."""
    args = build_parser().parse_args(argv)
    if args.out is not None:
        check_out_path(args.out, is_dir=False,
                       inputs=[args.bag, *([args.boat] if args.boat else [])])
    from slam.errors import EstimatorError
    from slam.extrinsics import ExtrinsicsConfig
    from tags.rig import pose_to_yaml
    from tools.errors import ToolError

    try:
        config = ExtrinsicsConfig(search_s=args.search)
    except EstimatorError as exc:
        raise ToolError(str(exc)) from exc
    calibration = calibrate_from_bag(
        args.bag, args.truth, world=args.world, camera=args.camera, boat=args.boat,
        every=args.every, max_duration_s=args.max_duration, config=config)
    result = calibration.result
    if args.out is not None:
        write_boat_yaml(calibration.boat_path, args.out, result.T_base_cam)
    diff_m, diff_deg = _difference(result.T_base_cam, calibration.T_base_cam_prior)
    payload: dict[str, Any] = {
        "T_base_cam": pose_to_yaml(result.T_base_cam),
        "time_offset_s": result.time_offset_s,
        "frames_read": calibration.frames_read,
        "frames_with_pose": calibration.frames_with_pose,
        "frames_used": result.frames_used,
        "frames_rejected": result.frames_rejected,
        "frames_unmatched": result.frames_unmatched,
        "residual_translation_m": result.residual_translation_m,
        "residual_rotation_deg": result.residual_rotation_deg,
        "boat": str(calibration.boat_path),
        "T_base_cam_prior": pose_to_yaml(calibration.T_base_cam_prior),
        "difference_translation_m": diff_m,
        "difference_rotation_deg": diff_deg,
        "wall_s": calibration.wall_s,
        "out": None if args.out is None else str(args.out),
    }
    if args.json:
        json.dump(payload, sys.stdout)
        sys.stdout.write("\n")
        return 0
    t = payload["T_base_cam"]
    print(f"T_base_cam: translation {t['translation']} m, rotation_xyzw {t['rotation_xyzw']}")
    print(f"time offset: {result.time_offset_s:+.4f} s (t_truth = t_camera + offset)")
    print(f"frames: {result.frames_used} used, {result.frames_rejected} rejected, "
          f"{result.frames_unmatched} outside the truth ({calibration.frames_with_pose} "
          f"with a pose of {calibration.frames_read} read)")
    print(f"residual median: {result.residual_translation_m * 1000:.1f} mm, "
          f"{result.residual_rotation_deg:.2f} deg")
    print(f"vs {calibration.boat_path}: {diff_m * 1000:.1f} mm, {diff_deg:.2f} deg")
    if args.out is not None:
        print(f"wrote {args.out}")
    return 0
