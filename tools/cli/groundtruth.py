"""`berth groundtruth`: truth (base_link in map) from a hovering drone's overhead video.

Every frame is measured on its own: the map -> image mapping from the pool's fixed
references (water edges, the dock's faces, the yellow circle on the dock), then the
boat from its colour markers (boat.yaml `overhead_markers`, default the simulator's pink
stern dot and green bow stripe). Frames whose references or markers cannot be measured
are dropped and counted in quality.csv, never filled in.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tools.cli.args import BerthParser, check_out_path, number
from tools.errors import ToolError

EXAMPLE = """\
examples:
  berth sim --seed 7 --no-images --overhead --out out/sim7
  berth groundtruth out/sim7/overhead.mp4 --world out/sim7/world.yaml \\
      --boat out/sim7/boat.yaml --imu-bag out/sim7/run.bag --out out/gt7
  berth evaluate out/replay/estimate.tum --truth out/gt7/truth.tum
  berth groundtruth drone.mp4 --world world.yaml --boat boat.yaml --camera mini_se.yaml \\
      --time-offset 1639008000.0 --no-preview --json --out out/gt
  berth sim --seed 7 --no-images --overhead-hard --out out/hard7
  berth groundtruth out/hard7/overhead.mp4 --camera out/hard7/overhead_camera.yaml \\
      --out out/gt_hard7

writes DIR/truth.tum (base_link in map, z = 0 on the water), quality.csv (per frame:
reference RMS px, marker confidence, why dropped), preview.mp4 (annotated; --no-preview
skips it) and groundtruth.json. Stamps: frame index / fps + offset, the offset found by
matching the video's yaw rate to the IMU gyro of --imu-bag (t_bag = t_video + offset),
else --time-offset (default 0: video time, not synchronised).
world.yaml and boat.yaml default to those beside the video, then datasets/pool.
A tilted camera needs --camera (its pose carries the deck markers, boat.yaml
overhead_markers.height above the water, to the map; without it they map as if on
the water); the rolling-shutter readout comes from --readout-ms or the camera YAML.
"""


def build_parser() -> argparse.ArgumentParser:
    """Return the `berth groundtruth` argument parser."""
    parser = BerthParser(
        prog="berth groundtruth", description=__doc__, epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("video", type=Path, help="the overhead video (mp4, mov, ...)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--world", type=Path, help="world.yaml (pool and dock)")
    parser.add_argument("--boat", type=Path, help="boat.yaml (length, beam, markers)")
    parser.add_argument("--camera", type=Path,
                        help="the drone camera's intrinsics (berth calibrate); default: an "
                             "undistorted image")
    parser.add_argument("--imu-bag", type=Path,
                        help="a bag whose IMU gyro the video is synchronised to")
    parser.add_argument("--imu-topic", help="IMU topic in --imu-bag (default: by type)")
    parser.add_argument("--time-offset", type=number("--time-offset", minimum=-1e9,
                                                     maximum=1e10), default=0.0,
                        help="without --imu-bag: stamp of the first frame, s (default 0)")
    parser.add_argument("--sync-window", type=number("--sync-window"), default=0.4,
                        help="yaw-rate averaging window of the sync, s (default 0.4)")
    parser.add_argument("--fps", type=number("--fps"),
                        help="frame rate, Hz (default: the container's)")
    parser.add_argument("--readout-ms", type=number("--readout-ms", strict=False, maximum=1000.0),
                        help="rolling-shutter readout, ms: each marker is stamped with its "
                             "row's time and both brought to the middle row's (default: the "
                             "camera YAML's rolling_shutter_readout_s, else 0: global shutter)")
    parser.add_argument("--no-preview", action="store_true",
                        help="do not write the annotated preview.mp4")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def _input_file(given: Path | None, name: str, video: Path) -> Path:
    from planning.world import default_dataset_dir

    if given is not None:
        if not given.is_file():
            raise ToolError(f"{given}: no such file")
        return given
    for candidate in (video.parent / name, default_dataset_dir() / name):
        if candidate.is_file():
            return candidate
    raise ToolError(f"no {name} beside {video} or in datasets/pool; pass it")


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Extract the truth as the arguments say; return the summary written as JSON.

    Raises:
        ToolError: bad input, or no frame measured.
        ConfigError: invalid world/boat/camera YAML.
        BagError: the IMU bag cannot be read.
    """
    import numpy as np

    from planning.world import load_world
    from tags.camera_yaml import load_camera_info
    from tags.rig import load_rig
    from tags.yamlio import atomic_write_text
    from tools.groundtruth import (
        extract_groundtruth,
        load_circle_centre,
        load_markers,
        load_occluders,
        reference_geometry,
        write_truth,
    )
    from tools.groundtruth.config import load_readout_s
    from tools.groundtruth.sync import gyro_from_bag, synchronise
    from tools.sim.overhead import circle_position_map

    video: Path = args.video
    if not video.is_file():
        raise ToolError(f"{video}: no such video")
    world_path = _input_file(args.world, "world.yaml", video)
    boat_path = _input_file(args.boat, "boat.yaml", video)
    world = load_world(world_path)
    refs = reference_geometry(world, load_circle_centre(world_path, circle_position_map(world)),
                              load_occluders(world_path))
    markers = load_markers(boat_path)
    camera = None
    readout_s = 0.0
    if args.camera is not None:
        if not args.camera.is_file():
            raise ToolError(f"{args.camera}: no such file")
        camera = load_camera_info(args.camera)
        readout_s = load_readout_s(args.camera)
    if args.readout_ms is not None:
        readout_s = 1e-3 * float(args.readout_ms)
    if args.imu_bag is not None and not args.imu_bag.exists():
        raise ToolError(f"{args.imu_bag}: no such bag")
    out: Path = args.out
    progress = not args.json and sys.stderr.isatty()
    result = extract_groundtruth(video, out, refs, markers, camera=camera, fps=args.fps,
                                 readout_s=readout_s, preview=not args.no_preview,
                                 progress=progress)
    summary: dict[str, Any] = {
        "video": str(video), "frames": result.frames, "measured": result.measured,
        "dropped": dict(sorted(result.dropped.items())),
        "fps": result.fps, "size_px": list(result.size_px), "readout_s": readout_s,
        "frames_per_s": result.frames / result.wall_s if result.wall_s > 0 else math.nan,
    }
    if result.measured == 0:
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(result.dropped.items()))
        raise ToolError(f"{video}: no frame could be measured ({result.frames} dropped: "
                        f"{reasons}); see {result.files['quality']}")
    if args.imu_bag is not None:
        rig = load_rig(boat_path)
        gyro = gyro_from_bag(args.imu_bag, np.asarray(rig.T_base_imu.rotation().matrix()),
                             args.imu_topic)
        sync = synchronise(result.poses.video_time_s, result.poses.heading_rad, gyro,
                           window_s=args.sync_window)
        offset = sync.offset_s
        summary.update(sync_offset_s=sync.offset_s, sync_sigma_s=sync.sigma_s,
                       sync="imu yaw rate", sync_pairs=sync.pairs,
                       sync_correlation=sync.correlation,
                       sync_rate_rms_radps=sync.rate_rms_radps)
    else:
        offset = float(args.time_offset)
        summary.update(sync_offset_s=None, sync_sigma_s=None,
                       sync=f"none: stamps are frame index / fps + {offset:g} s")
    truth_path = out / "truth.tum"
    write_truth(truth_path, result.poses, offset,
                header=f"berth groundtruth {video.name}: base_link in map, "
                       f"t = frame / {result.fps:g} + {offset:.9f} s"
                       + (f" + {readout_s * (result.size_px[1] - 1) / (2 * result.size_px[1]):.6f}"
                          f" s (the middle row of a "
                          f"{1000 * readout_s:g} ms readout)" if readout_s > 0 else ""))
    files = {name: str(path) for name, path in result.files.items()}
    files["truth"] = str(truth_path)
    files["summary"] = str(out / "groundtruth.json")
    summary["files"] = files
    summary["wall_s"] = result.wall_s
    atomic_write_text(out / "groundtruth.json", json.dumps(summary, indent=2) + "\n")
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth groundtruth`; return the exit code."""
    args = build_parser().parse_args(argv)
    check_out_path(args.out, is_dir=True, inputs=[args.video])
    summary = run(args)
    if args.json:
        print(json.dumps(summary))
        return 0
    dropped = ", ".join(f"{k} {v}" for k, v in summary["dropped"].items()) or "none"
    print(f"{summary['measured']}/{summary['frames']} frames measured "
          f"({summary['frames_per_s']:.1f} frames/s); dropped: {dropped}")
    if summary["sync_offset_s"] is None:
        print(f"not synchronised: {summary['sync']}")
    else:
        print(f"sync offset {summary['sync_offset_s']:.4f} s "
              f"+- {1000 * summary['sync_sigma_s']:.1f} ms (t_bag = t_video + offset)")
    print(f"wrote {summary['files']['truth']}")
    return 0
