"""`berth calibrate`: fit camera intrinsics from checkerboard images; write camera_info YAML."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from tools.cli.args import BerthParser, check_out_path, number

EXAMPLE = """example:
  berth calibrate calib/IMG_*.JPG --board 7x5 --square 0.03 --out camera.yaml
  berth calibrate frames/*.png --board 9x6 --square 0.05 --fisheye --out fisheye.yaml --json
"""


def parse_board(text: str) -> tuple[int, int]:
    """Parse `COLSxROWS` (inner corners) into (cols, rows)."""
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected COLSxROWS like 7x5, got {text!r}") from None
    if cols < 2 or rows < 2:
        raise argparse.ArgumentTypeError(f"needs at least 2x2 inner corners, got {text}")
    return cols, rows


def build_parser() -> argparse.ArgumentParser:
    """Return the calibrate argument parser."""
    parser = BerthParser(
        prog="berth calibrate", description=__doc__.splitlines()[0], epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("images", nargs="+", type=Path, metavar="IMAGE")
    parser.add_argument("--board", required=True, type=parse_board, metavar="COLSxROWS",
                        help="inner corners of the checkerboard")
    parser.add_argument("--square", required=True,
                        type=number("--square", maximum=10.0), metavar="M",
                        help="square side, m")
    parser.add_argument("--fisheye", action="store_true",
                        help="fit the equidistant (Kannala-Brandt) model")
    parser.add_argument("--k3", action="store_true", help="pinhole: also fit k3")
    parser.add_argument("--tangential", action="store_true", help="pinhole: also fit p1, p2")
    parser.add_argument("--max-view-rms",
                        type=number("--max-view-rms", maximum=1000.0), default=3.0, metavar="PX",
                        help="drop views reprojecting worse than this, px")
    parser.add_argument("--out", type=Path, required=True, help="camera_info YAML to write")
    parser.add_argument("--coverage", type=Path, default=None, metavar="PNG",
                        help="coverage picture (default: next to --out)")
    parser.add_argument("--name", default="camera", help="camera_name in the YAML")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth calibrate`."""
    args = build_parser().parse_args(argv)
    check_out_path(args.out, is_dir=False, inputs=args.images)
    import cv2

    from tags.calibrate import CalibrationModel, Checkerboard, calibrate_camera, coverage_image
    from tags.camera_yaml import save_camera_info
    from tags.images import load_image_gray
    from tags.types import CameraInfo

    board = Checkerboard(args.board[0], args.board[1], args.square)
    views = [(str(p), load_image_gray(p)) for p in args.images]
    model = CalibrationModel.FISHEYE if args.fisheye else CalibrationModel.PINHOLE
    result = calibrate_camera(views, board, model, max_view_rms_px=args.max_view_rms,
                              fit_k3=args.k3, fit_tangential=args.tangential)
    info = result.camera_info
    info = CameraInfo(info.width, info.height, info.K, info.D, info.distortion_model,
                      args.name)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_camera_info(args.out, info)
    coverage = args.coverage or args.out.with_name(args.out.stem + "_coverage.png")
    cv2.imwrite(str(coverage), coverage_image(result))
    for name, reason in result.dropped.items():
        sys.stderr.write(f"berth calibrate: dropped {name}: {reason}\n")
    K = info.K
    summary = {
        "model": info.distortion_model,
        "image_size": [info.width, info.height],
        "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
        "D": [float(v) for v in info.D],
        "rms_px": result.rms_px,
        "per_image_rms_px": result.per_image_rms_px,
        "views_used": len(result.per_image_rms_px),
        "dropped": result.dropped,
        "out": str(args.out),
        "coverage_png": str(coverage),
    }
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"{info.distortion_model}: fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2]:.2f} "
              f"cy {K[1, 2]:.2f}  D {[round(float(v), 5) for v in info.D]}")
        print(f"RMS {result.rms_px:.3f} px over {len(result.per_image_rms_px)} views "
              f"({len(result.dropped)} dropped); wrote {args.out} and {coverage}")
    return 0
