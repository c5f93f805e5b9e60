"""`berth detect`: find AprilTags in images or a bag; print or draw them with their poses."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tools.cli.args import BerthParser, number

EXAMPLE = """example:
  berth detect frame.png --json
  berth detect run.bag --draw out/detections        # camera from the bag's camera_info
  berth detect IMG_*.JPG --no-world --size 0.1 --camera my_camera.yaml --draw out/
"""

_DATASET = Path(__file__).resolve().parents[2] / "datasets" / "pool"
_BAG_SUFFIXES = (".bag", ".mcap", ".db3")


def build_parser() -> argparse.ArgumentParser:
    """Return the detect argument parser."""
    parser = BerthParser(
        prog="berth detect", description=__doc__.splitlines()[0], epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("inputs", nargs="+", type=Path, metavar="IMAGE|BAG",
                        help="image files, or one bag (file or ROS2 bag directory)")
    parser.add_argument("--camera", type=Path, default=None,
                        help="camera_info YAML (default: the bag's camera_info, else "
                             "datasets/pool/camera.yaml)")
    parser.add_argument("--world", type=Path, default=_DATASET / "world.yaml",
                        help="world.yaml with the tag layout (ids and sizes)")
    parser.add_argument("--no-world", action="store_true",
                        help="report every detection (repeats of an id too), all of size --size")
    parser.add_argument("--size", type=number("--size", maximum=10.0), default=None, metavar="M",
                        help="tag size (black square) for --no-world, m")
    parser.add_argument("--family", default=None,
                        help="tag family (default: the world's, else tag36h11)")
    parser.add_argument("--image-topic", default=None, help="bag image topic to read")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--draw", type=Path, default=None, metavar="DIR",
                        help="write each frame with its detections and tag axes")
    return parser


def _frames_from_bag(path: Path, topic: str | None) -> tuple[Iterator[tuple[str, int, Any]],
                                                             Any]:
    from tags.types import ImageFrame
    from tools.bags import BagSource, TopicKind, decode_image

    topics: dict[TopicKind | str, str] | None = {TopicKind.IMAGE: topic} if topic else None
    source = BagSource(path, topics=topics, kinds=(TopicKind.IMAGE, TopicKind.CAMERA_INFO),
                       required=(TopicKind.IMAGE,))
    info = source.first_camera_info()

    def frames() -> Iterator[tuple[str, int, Any]]:
        for item in source.records(only=(TopicKind.IMAGE,)):
            if isinstance(item.record, ImageFrame):
                yield f"{item.stamp_ns}", item.stamp_ns, decode_image(item.record,
                                                                      topic=item.topic)
    return frames(), info


def _frames_from_images(paths: Sequence[Path]) -> Iterator[tuple[str, int, Any]]:
    from tags.images import load_image_gray

    for index, path in enumerate(paths):
        yield str(path), index, load_image_gray(path)


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth detect`."""
    args = build_parser().parse_args(argv)
    from tags.camera import CameraModel
    from tags.camera_yaml import load_camera_info
    from tags.detect import DetectorConfig, TagDetector
    from tags.errors import DetectionError
    from tags.layout import load_tag_layout

    is_bag = len(args.inputs) == 1 and (args.inputs[0].suffix in _BAG_SUFFIXES
                                        or args.inputs[0].is_dir())
    bag_info = None
    if is_bag:
        frames, bag_info = _frames_from_bag(args.inputs[0], args.image_topic)
    else:
        frames = _frames_from_images(args.inputs)
    if args.camera is not None:
        info = load_camera_info(args.camera)
    elif bag_info is not None:
        info = bag_info
    else:
        info = load_camera_info(_DATASET / "camera.yaml")
    camera = CameraModel(info)
    layout = None if args.no_world else load_tag_layout(args.world)
    if args.no_world and args.size is None:
        raise DetectionError("--no-world needs --size (the tags' black-square side, m)")
    family = args.family or (layout.family if layout is not None else "tag36h11")
    detector = TagDetector(camera, layout, DetectorConfig(family=family),
                           default_size_m=args.size)
    results = []
    for name, stamp_ns, image in frames:
        if (image.shape[1], image.shape[0]) != camera.size:
            raise DetectionError(f"{name}: image is {image.shape[1]}x{image.shape[0]}, "
                                 f"the camera {camera.size[0]}x{camera.size[1]}; pass --camera")
        observations = detector.detect(image, stamp_ns)
        results.append({"frame": name, "stamp_ns": stamp_ns,
                        "tags": [_as_json(o) for o in observations]})
        if not args.json:
            ids = " ".join(str(o.tag_id) for o in observations) or "-"
            print(f"{name}: {len(observations)} tags: {ids}")
        if args.draw is not None:
            _draw(args.draw, name, image, observations, camera)
    summary = {"frames": len(results), "camera": list(camera.size), "family": family,
               "stats": dict(detector.stats), "detections": results}
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    return 0


def _as_json(obs: Any) -> dict[str, Any]:
    t = np.asarray(obs.best.T_cam_tag.translation())
    return {
        "id": obs.tag_id,
        "corners_px": np.round(obs.corners_px, 3).tolist(),
        "size_m": obs.size_m,
        "t_cam_tag_m": np.round(t, 4).tolist(),
        "range_m": round(obs.range_m, 4),
        "viewing_angle_deg": round(float(np.degrees(obs.viewing_angle_rad)), 2),
        "ambiguity_ratio": round(obs.ambiguity_ratio, 4),
        "reprojection_rms_px": [round(s.reprojection_rms_px, 4) for s in obs.solutions],
        "decision_margin": round(float(obs.decision_margin), 2),
        "hamming": obs.hamming,
    }


def _draw(out_dir: Path, name: str, image: Any, observations: Sequence[Any],
          camera: Any) -> None:
    import cv2

    out_dir.mkdir(parents=True, exist_ok=True)
    canvas = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    for obs in observations:
        pts = obs.corners_px.astype(np.float32)
        cv2.polylines(canvas, [np.round(pts).astype(np.int32)], True, (0, 255, 0), 2,
                      cv2.LINE_AA)
        # Official TL corner marked: the corner order is the thing that goes wrong.
        cv2.circle(canvas, tuple(int(v) for v in np.round(pts[0])), 5, (0, 0, 255), -1)
        T = obs.best.T_cam_tag
        axis_m = 0.5 * obs.size_m
        points = np.array([[0, 0, 0], [axis_m, 0, 0], [0, axis_m, 0], [0, 0, axis_m]], float)
        pixels = camera.project(np.array([T.transformFrom(p) for p in points]))
        if np.all(np.isfinite(pixels)):
            origin = tuple(int(v) for v in np.round(pixels[0]))
            for end, color in zip(pixels[1:], ((0, 0, 255), (0, 255, 0), (255, 0, 0))):
                cv2.line(canvas, origin, tuple(int(v) for v in np.round(end)), color, 2,
                         cv2.LINE_AA)
        cv2.putText(canvas, str(obs.tag_id), tuple(int(v) for v in np.round(pts.mean(0))),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 200, 255), 2, cv2.LINE_AA)
    stem = Path(name).stem if not name.isdigit() else f"frame_{name}"
    cv2.imwrite(str(out_dir / f"{stem}_tags.png"), canvas)
