"""`berth map`: survey tag poses from a recording, anchored by known tags.

Example:
  berth map run.bag --anchor-tags 1 2 --world datasets/pool/world.yaml --out surveyed.yaml

Detections come from the bag's apriltag_msgs topic when it has one (corners shifted by
--corner-offset to OpenCV's pixel convention), otherwise from its images with berth's
detector (an ar_track_alvar topic holds poses without corners and is not used); the
summary says which. Tags not among the anchors are re-estimated (their world.yaml poses, if any,
are ignored; their sizes are kept); tags absent from the world get --tag-size.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from tools.cli.args import BerthParser, check_out_path, count, number

EXAMPLE = "berth map run.bag --anchor-tags 1 2 --world world.yaml --out surveyed.yaml"


def build_parser() -> argparse.ArgumentParser:
    """Return the verb's parser."""
    parser = BerthParser(
        prog="berth map", description=__doc__, epilog=f"example:\n  {EXAMPLE}",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bags", nargs="+", type=Path, help="bag file(s) or ROS2 bag dirs")
    parser.add_argument("--anchor-tags", nargs="+", type=int, required=True,
                        help="ids of tags whose world.yaml poses are known")
    parser.add_argument("--world", type=Path, help="world.yaml (default: datasets/pool)")
    parser.add_argument("--camera", type=Path,
                        help="camera.yaml (default: the bag's camera_info, else datasets/pool)")
    parser.add_argument("--tag-size", type=number("--tag-size", maximum=10.0), default=None,
                        help="side of tags not in the world, m (default: the anchors' size)")
    parser.add_argument("--corner-offset",
                        type=number("--corner-offset", strict=False, maximum=10.0), default=0.5,
                        help="subtracted from apriltag_msgs corners, px (AprilRobotics: 0.5)")
    parser.add_argument("--max-frames", type=count("--max-frames", maximum=10_000_000), default=600,
                        help="frames in the adjustment (evenly subsampled)")
    parser.add_argument("--image-topic", help="image topic override")
    parser.add_argument("--tags-topic", help="apriltag_msgs topic override")
    parser.add_argument("--out", type=Path, required=True, help="surveyed world.yaml to write")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    return parser


def _tag_source(source: Any, args: argparse.Namespace, kinds: Any) -> str:
    """Return "tags" (apriltag_msgs corners) or "images"; set `args.source_used`.

    ar_track_alvar publishes poses without corners, which a survey cannot adjust, so a
    bag holding only those plus images is surveyed from its images.

    Raises:
        ToolError: the bag has neither corners nor images.
    """
    from tools.errors import ToolError

    tags_topic = source.topic(kinds.TAGS)
    image_topic = source.topic(kinds.IMAGE)
    types = source.inventory.topic_types()
    has_corners = tags_topic is not None and not types[tags_topic].endswith("/AlvarMarkers")
    if has_corners and not (args.image_topic and not args.tags_topic):
        args.source_used = f"apriltag_msgs corners ({tags_topic})"
        return "tags"
    if image_topic is not None:
        args.source_used = f"images ({image_topic})"
        return "images"
    why = (f"{tags_topic} is ar_track_alvar (poses, no corners)" if tags_topic
           else "no apriltag_msgs topic")
    raise ToolError(f"{', '.join(str(b) for b in args.bags)}: nothing to survey from: "
                    f"{why} and no image topic")


def _frames_from_bag(args: argparse.Namespace, camera: Any, sizes: dict[int, float],
                     default_size_m: float) -> list[tuple[int, list[Any]]]:
    from tags.pose import observe_tag
    from tags.types import ImageFrame, TagDetections
    from tools.bags import BagSource, TopicKind, decode_image

    topics: dict[TopicKind | str, str] = {}
    if args.image_topic:
        topics[TopicKind.IMAGE] = args.image_topic
    if args.tags_topic:
        topics[TopicKind.TAGS] = args.tags_topic
    source = BagSource(args.bags, topics=topics, kinds=(TopicKind.TAGS, TopicKind.IMAGE),
                       apriltag_corner_offset_px=args.corner_offset)
    use_tags = _tag_source(source, args, TopicKind) == "tags"
    detector = None
    if not use_tags:
        from tags.detect import TagDetector

        detector = TagDetector(camera, None, default_size_m=default_size_m)
    frames: list[tuple[int, list[Any]]] = []
    kind = TopicKind.TAGS if use_tags else TopicKind.IMAGE
    for item in source.records(only=(kind,)):
        observations = []
        record = item.record
        if isinstance(record, TagDetections):
            for det in record.corners:
                obs = observe_tag(item.stamp_ns, det.tag_id, det.corners_px,
                                  sizes.get(det.tag_id, default_size_m), camera)
                if obs is not None:
                    observations.append(obs)
        elif isinstance(record, ImageFrame) and detector is not None:
            image = decode_image(record)
            for obs in detector.detect(image, item.stamp_ns):
                size = sizes.get(obs.tag_id, default_size_m)
                if abs(size - obs.size_m) > 1e-9:
                    obs = observe_tag(obs.stamp_ns, obs.tag_id, obs.corners_px, size, camera)
                if obs is not None:
                    observations.append(obs)
        if observations:
            frames.append((item.stamp_ns, observations))
    return frames


def _position_sigmas(result: Any) -> dict[str, list[float]]:
    import numpy as np

    out = {}
    for tag_id in result.surveyed_ids:
        cov = result.layout.tags[tag_id].covariance
        if cov is not None:
            out[str(tag_id)] = [float(np.sqrt(v)) for v in np.diag(cov)[3:]]
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth map`; return the exit code."""
    args = build_parser().parse_args(argv)
    # --out may be the --world file itself: the survey updates it in place (atomically,
    # after reading it), which is how `berth import tagslam` -> `berth map` is used.
    check_out_path(args.out, is_dir=False, inputs=args.bags)
    import numpy as np

    from planning.world import default_dataset_dir, load_world, save_world
    from slam.errors import EstimatorError
    from slam.mapping import MappingConfig, survey_tags
    from tags.camera import CameraModel
    from tags.camera_yaml import load_camera_info
    from tags.layout import TagLayout, layout_to_yaml, load_tag_layout
    from tags.yamlio import dump_yaml, load_yaml

    world_path = args.world or default_dataset_dir() / "world.yaml"
    # A world.yaml without pool and dock (a hand-held or wheeled rig) is just its tags.
    raw = dict(load_yaml(world_path))
    world_tags = load_world(world_path).tags if "pool" in raw else load_tag_layout(world_path)
    missing = [i for i in args.anchor_tags if i not in world_tags]
    if missing:
        raise EstimatorError(f"{world_path}: anchor tag(s) {missing} are not in the world")
    anchors = TagLayout(world_tags.family, {i: world_tags.tags[i] for i in args.anchor_tags})
    sizes = {spec.tag_id: spec.size_m for spec in world_tags}
    default_size = args.tag_size or float(np.median([anchors.tags[i].size_m
                                                      for i in args.anchor_tags]))
    if args.camera:
        camera = CameraModel(load_camera_info(args.camera))
    else:
        from tools.bags import BagSource, TopicKind

        info = BagSource(args.bags, kinds=(TopicKind.CAMERA_INFO,)).first_camera_info()
        camera = CameraModel(info if info is not None else
                             load_camera_info(default_dataset_dir() / "camera.yaml"))
    frames = _frames_from_bag(args, camera, sizes, default_size)
    result = survey_tags(frames, anchors, camera, MappingConfig(max_frames=args.max_frames))
    if "pool" in raw:
        save_world(args.out, replace(load_world(world_path), tags=result.layout))
    else:
        dump_yaml(args.out, {**raw, **layout_to_yaml(result.layout)})
    summary = {
        "out": str(args.out), "anchors": list(args.anchor_tags),
        "surveyed": list(result.surveyed_ids), "frames_used": result.frames_used,
        "rms_px": result.rms_px, "source": args.source_used,
        "position_sigma_m": _position_sigmas(result),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        sys.stdout.write(f"surveyed {len(result.surveyed_ids)} tags {list(result.surveyed_ids)} "
                         f"from {result.frames_used} frames of {args.source_used}, "
                         f"rms {result.rms_px:.2f} px "
                         f"-> {args.out}\n")
    return 0
