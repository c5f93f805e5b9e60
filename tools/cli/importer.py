"""`berth import`: turn another tool's example folder into the files berth replays.

Formats: `tagslam` (a berndpfrommer/tagslam_test example: tagslam.yaml, camera_poses.yaml,
cameras.yaml, reference.bag). Writes OUT/world.yaml (tags only: no pool or dock),
OUT/camera.yaml, OUT/boat.yaml (T_base_cam = the rig's camera, no IMU) and OUT/truth.tum
(TagSLAM's own estimate in the frame berth estimates: a peer's answer, not truth).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from tools.cli.args import BerthParser, check_out_path

EXAMPLE = """\
example (a moving camera among tags of which only some are surveyed):
  berth import tagslam tagslam_test/test_16 --out out/t16
  berth map tagslam_test/test_16/tag_detections.bag --anchor-tags 2 \\
      --world out/t16/world.yaml --camera out/t16/camera.yaml --out out/t16/world.yaml
  berth replay tagslam_test/test_16/tag_detections.bag --world out/t16/world.yaml \\
      --camera out/t16/camera.yaml --boat out/t16/boat.yaml --truth out/t16/truth.tum \\
      --no-imu --platform free --json
A static camera watching a moving board (test_23) needs no survey: map is the board.
"""

FORMATS = ("tagslam",)


def build_parser() -> argparse.ArgumentParser:
    """Return the verb's parser."""
    parser = BerthParser(
        prog="berth import", description=__doc__, epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("format", choices=FORMATS, help="what the folder holds")
    parser.add_argument("folder", type=Path, help="the example folder")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="folder to write world.yaml, camera.yaml, boat.yaml, truth.tum")
    parser.add_argument("--camera", default="cam0", help="camera of cameras.yaml (cam0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def main(argv: Sequence[str]) -> int:
    """Run `berth import`; return the exit code."""
    args = build_parser().parse_args(argv)
    check_out_path(args.out, is_dir=True, inputs=[args.folder])
    from tools.errors import ToolError
    from tools.replay.tagslam import import_tagslam

    if not args.folder.is_dir():
        raise ToolError(f"{args.folder}: not a folder")
    result = import_tagslam(args.folder, args.out, args.camera)
    if args.json:
        json.dump(result.as_dict(), sys.stdout)
        sys.stdout.write("\n")
    else:
        survey = (f"; survey the other tags with `berth map ... --anchor-tags "
                  f"{' '.join(map(str, result.known_tags))}`" if result.survey_needed else "")
        print(f"wrote {args.out}/world.yaml ({len(result.known_tags)} known tags, map = "
              f"{result.frame}), camera.yaml, boat.yaml, truth.tum "
              f"({result.reference_poses} poses){survey}")
    return 0
