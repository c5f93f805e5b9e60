"""Benchmark tags/: detection accuracy on rendered frames with truth, calibration against
references (the real tag photos are `tools.bench.photos`), and ms/frame against plain
OpenCV and AprilTag 3.

    berth bench tags --json            # the full run (a few minutes)
    berth bench tags --json --quick    # fewer frames

Timing is single-threaded for every detector (`cv2.setNumThreads(1)`, pupil-apriltags
`nthreads=1`): the boat's computer gives the detector one core. All detectors run on the
same frames in the same process, interleaved frame by frame, so machine load hits them
alike; medians are reported.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import gtsam
import numpy as np

from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tags.detect import TagDetector
from tags.family import aruco_dictionary
from tags.layout import TagLayout, TagSpec
from tags.synthetic import (
    random_tag_scene,
    render_tags,
    textured_background,
)
from tags.types import Corners, Image, Pose3, TagObservation
from tools.bench.seeds import FIRST_BENCHMARK_SEED
from tools.bench.tags_calibration import calibration

ROOT = Path(__file__).resolve().parents[2]
POOL = ROOT / "datasets" / "pool"
PHOTOS = ROOT / ".." / "shared" / "realdata" / "swatbotics_apriltag" / "mapping_feb_2014"
RANGE_BINS_M = (0.0, 1.0, 2.0, 3.0, 5.0)
MIN_SIDE_PX = 20.0
RESOLUTIONS = ((1280, 720), (1920, 1080))


class Frame:
    """One benchmark frame: image, true corners per id, true poses, camera pose."""

    def __init__(self, image: Image, corners: dict[int, Corners], T_cam_tag: dict[int, Pose3],
                 T_map_cam: Pose3, source: str) -> None:
        self.image = image
        self.corners = corners
        self.T_cam_tag = T_cam_tag
        self.T_map_cam = T_map_cam
        self.source = source


def _side_px(corners: Corners) -> float:
    return float(np.min(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)))


def _docking_poses(count: int) -> list[Pose3]:
    from tags.frames import pose2d_to_pose3

    # An approach from the pool into the berth, weaving, ending nearly docked.
    poses = []
    for i in range(count):
        s = i / max(count - 1, 1)
        x = 2.0 - 1.85 * s
        y = 0.35 * math.sin(3.0 * s) * (1.0 - s)
        heading = math.pi + 0.35 * math.sin(5.0 * s) * (1.0 - 0.7 * s)
        poses.append(pose2d_to_pose3(x, y, heading))
    return poses


def sim_frames(width: int, height: int, count: int, seed: int) -> tuple[list[Frame], Any]:
    """Render frames of the default pool with tools.sim (truth from the renderer)."""
    from planning.world import load_world
    from tags.rig import load_rig
    from tools.sim.render import Renderer

    world = load_world(POOL / "world.yaml")
    camera = CameraModel(load_camera_info(POOL / "camera.yaml")).scaled(width, height)
    rig = load_rig(POOL / "boat.yaml")
    renderer = Renderer(world, camera, rig.T_base_cam, seed=seed)
    frames = []
    for index, T_map_base in enumerate(_docking_poses(count)):
        image = renderer.render(T_map_base, index * 66_666_667)
        truth = renderer.visible_tags(T_map_base)
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        frames.append(Frame(gray, {t.tag_id: t.corners_px for t in truth},
                            {t.tag_id: t.T_cam_tag for t in truth},
                            T_map_base.compose(rig.T_base_cam), f"sim seed {seed}"))
    return frames, (camera, world.tags)


def synthetic_frames(camera: CameraModel, count: int, seed: int
                     ) -> tuple[list[Frame], TagLayout]:
    """Random tag scenes rendered with tags.synthetic (map frame = camera frame)."""
    frames = []
    specs: dict[int, TagSpec] = {}
    for index in range(count):
        rng = np.random.default_rng([seed, index])
        w, h = camera.size
        tags = random_tag_scene(camera, rng, 10, max_off_axis_deg=78.0,
                                ids=[index * 10 + k for k in range(10)])
        image, truth = render_tags(camera, tags, textured_background(w, h, rng),
                                   noise_std=2.0, rng=rng, blur_sigma_px=0.5)
        for t in tags:
            specs[t.tag_id] = TagSpec(t.tag_id, t.size_m, t.T_cam_tag)
        frames.append(Frame(image, truth, {t.tag_id: t.T_cam_tag for t in tags},
                            gtsam.Pose3(), "synthetic"))
    return frames, TagLayout("tag36h11", specs)


def _rotation_error_rad(a: Pose3, b: Pose3) -> float:
    return float(np.linalg.norm(gtsam.Rot3.Logmap(a.rotation().between(b.rotation()))))


def accuracy(frames: Sequence[Frame], detector: TagDetector, use_layout_only: bool = True
             ) -> dict[str, Any]:
    """Recall of tags >= 20 px, corner RMSE, wrong-branch rate per range bin.

    A detection is on the wrong branch when its best IPPE solution is further (in
    rotation) from the true pose than its second one.
    """
    expected = found = false_ids = 0
    errors: list[np.ndarray] = []
    branch: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for frame in frames:
        observations = {o.tag_id: o for o in detector.detect(frame.image, 0)}
        false_ids += len(set(observations) - set(frame.corners))
        for tag_id, corners in frame.corners.items():
            if _side_px(corners) < MIN_SIDE_PX:
                continue
            expected += 1
            obs = observations.get(tag_id)
            if obs is None:
                continue
            found += 1
            errors.append(np.linalg.norm(obs.corners_px - corners, axis=1))
            _count_branch(obs, frame.T_cam_tag[tag_id], branch)
    all_errors = np.concatenate(errors) if errors else np.zeros(0)
    return {
        "frames": len(frames),
        "tags_ge_20px": expected,
        "found": found,
        "recall": found / expected if expected else float("nan"),
        "false_ids": false_ids,
        "corner_rmse_px": float(np.sqrt(np.mean(all_errors**2))) if errors else float("nan"),
        "corner_p95_px": float(np.percentile(all_errors, 95)) if errors else float("nan"),
        "wrong_branch": {k: {"detections": v[1], "wrong": v[0],
                             "rate": v[0] / v[1] if v[1] else None}
                         for k, v in sorted(branch.items())},
    }


def _count_branch(obs: TagObservation, T_true: Pose3, branch: dict[str, list[int]]) -> None:
    distance = float(np.linalg.norm(np.asarray(T_true.translation())))
    label = "beyond"
    for lo, hi in itertools.pairwise(RANGE_BINS_M):
        if lo <= distance < hi:
            label = f"{lo:.0f}-{hi:.0f}m"
    errors = [_rotation_error_rad(s.T_cam_tag, T_true) for s in obs.solutions]
    branch[label][1] += 1
    if len(errors) > 1 and errors[0] > errors[1]:
        branch[label][0] += 1


def _merge_branch(*parts: dict[str, Any]) -> dict[str, Any]:
    merged: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for part in parts:
        for label, row in part.items():
            merged[label][0] += row["wrong"]
            merged[label][1] += row["detections"]
    return {k: {"detections": v[1], "wrong": v[0], "rate": v[0] / v[1] if v[1] else None}
            for k, v in sorted(merged.items())}


def _apriltag3(quad_decimate: float) -> Any:
    """Return a pupil-apriltags detector (single thread) that is never destroyed.

    pupil-apriltags frees the tag families before the detector that still points at
    them, which segfaults (pupil-labs/apriltags#65); the benchmark leaks its two
    detectors instead of crashing at their `__del__`.
    """
    import pupil_apriltags

    detector = pupil_apriltags.Detector(families="tag36h11", nthreads=1,
                                        quad_decimate=quad_decimate)
    _KEEP_ALIVE.append(detector)
    return detector


_KEEP_ALIVE: list[Any] = []


def _release_apriltag3() -> None:
    for detector in _KEEP_ALIVE:
        detector.tag_detector_ptr = None  # skip the crashing destructor (see above)


def _median_ms(samples: list[float]) -> float:
    return float(np.median(samples)) * 1000.0 if samples else float("nan")


def timing(frames: Sequence[Frame], camera: CameraModel, layout: TagLayout,
           roi_repeats: int) -> dict[str, float]:
    """Time every detector on the same frames, interleaved; return median ms/frame."""
    detectors: dict[str, Callable[[Frame], object]] = {}
    berth = TagDetector(camera, layout)
    detectors["berth"] = lambda f: berth.detect(f.image, 0)
    roi = TagDetector(camera, layout)
    detectors["berth_roi"] = lambda f: roi.detect(f.image, 0, f.T_map_cam)
    plain = cv2.aruco.ArucoDetector(aruco_dictionary("tag36h11"))
    detectors["opencv_plain"] = lambda f: plain.detectMarkers(f.image)
    try:
        at3 = _apriltag3(1.0)
        at3_d2 = _apriltag3(2.0)
        detectors["apriltag3"] = lambda f: at3.detect(f.image)
        detectors["apriltag3_decimate2"] = lambda f: at3_d2.detect(f.image)
    except ImportError:
        pass
    samples: dict[str, list[float]] = defaultdict(list)
    cpu_samples: dict[str, list[float]] = defaultdict(list)
    for warm_up in detectors.values():
        warm_up(frames[0])  # lazy tables, views: lazy tables, views
    for repeat in range(roi_repeats):
        for frame in frames:
            for name, detect in detectors.items():
                if repeat > 0 and name != "berth_roi":
                    continue  # the others are timed once per frame
                # Wall time and this thread's CPU time: on a loaded machine the wall
                # clock also counts the time other processes held the core.
                start, start_cpu = time.perf_counter(), time.thread_time()
                detect(frame)
                cpu_samples[name].append(time.thread_time() - start_cpu)
                samples[name].append(time.perf_counter() - start)
    out = {name: _median_ms(values) for name, values in samples.items()}
    out.update({f"{name}_cpu": _median_ms(values) for name, values in cpu_samples.items()})
    out["berth_roi_full_frame_passes"] = float(roi.stats["full_frame_passes"])
    out["berth_roi_frames"] = float(roi.stats["frames"])
    return out


def consecutive_frames(width: int, height: int, count: int, seed: int) -> tuple[list[Frame], Any]:
    """Render `count` consecutive 15 Hz frames of the docking approach (a tracking run)."""
    from planning.world import load_world
    from tags.rig import load_rig
    from tools.sim.render import Renderer

    world = load_world(POOL / "world.yaml")
    camera = CameraModel(load_camera_info(POOL / "camera.yaml")).scaled(width, height)
    rig = load_rig(POOL / "boat.yaml")
    renderer = Renderer(world, camera, rig.T_base_cam, seed=seed)
    # 200 poses over the 1.85 m approach: ~0.14 m/s at 15 Hz, from 0.6 m into it.
    poses = _docking_poses(200)[60:60 + count]
    frames = []
    for index, T_map_base in enumerate(poses):
        image = renderer.render(T_map_base, index * 66_666_667)
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        truth = renderer.visible_tags(T_map_base)
        frames.append(Frame(gray, {t.tag_id: t.corners_px for t in truth},
                            {t.tag_id: t.T_cam_tag for t in truth},
                            T_map_base.compose(rig.T_base_cam), f"sim seed {seed} 15 Hz"))
    return frames, (camera, world.tags)


def tracking_timing(frames: Sequence[Frame], camera: CameraModel, layout: TagLayout,
                    repeats: int) -> dict[str, float]:
    """Time ROI tracking on consecutive frames against plain OpenCV, interleaved.

    The prediction is the true camera pose. Frames with a full-frame pass are reported
    apart from tracked ones; `mean` includes them (the per-frame budget).
    """
    tracker = TagDetector(camera, layout)
    _ = tracker.views  # built once on the boat too, before the first frame
    tracker.detect(frames[0].image, 0, frames[0].T_map_cam)
    plain = cv2.aruco.ArucoDetector(aruco_dictionary("tag36h11"))
    tracked: list[float] = []
    full: list[float] = []
    plain_cpu: list[float] = []
    found = expected = 0
    for repeat in range(repeats):
        for index, frame in enumerate(frames):
            passes = tracker.stats["full_frame_passes"]
            start = time.thread_time()
            observations = tracker.detect(frame.image, index * 66_666_667, frame.T_map_cam)
            elapsed = time.thread_time() - start
            (full if tracker.stats["full_frame_passes"] > passes else tracked).append(elapsed)
            start = time.thread_time()
            plain.detectMarkers(frame.image)
            plain_cpu.append(time.thread_time() - start)
            if repeat == 0:
                wanted = {k for k, c in frame.corners.items() if _side_px(c) >= MIN_SIDE_PX}
                expected += len(wanted)
                found += len(wanted & {o.tag_id for o in observations})
    every = tracked + full
    return {
        "frames": float(len(frames)),
        "tracked_frame_cpu_ms": _median_ms(tracked),
        "full_frame_cpu_ms": _median_ms(full),
        "mean_cpu_ms": float(np.mean(every)) * 1000.0 if every else float("nan"),
        "opencv_plain_cpu_ms": _median_ms(plain_cpu),
        "recall_ge_20px": found / expected if expected else float("nan"),
        "full_frame_share": len(full) / len(every) if every else float("nan"),
    }


def run(quick: bool = False, seed: int = FIRST_BENCHMARK_SEED) -> dict[str, Any]:
    """Run the whole benchmark and return the JSON-ready result (see `_run`)."""
    try:
        return _run(quick, seed)
    finally:
        _release_apriltag3()  # else the process aborts at exit (see `_apriltag3`)


def _run(quick: bool, seed: int) -> dict[str, Any]:
    """Run the whole benchmark and return the JSON-ready result.

    Rendered and synthetic frames use a benchmark seed (>= 1000, never tuned on); the real
    photos are in `tools.bench.photos` (development and held-out sets, beside AprilTag 3).
    """
    cv2.setNumThreads(1)
    started = time.perf_counter()
    load_before = os.getloadavg()
    count = 6 if quick else 14
    sim, (sim_camera, sim_layout) = sim_frames(1280, 720, count, seed)
    synthetic_camera = CameraModel(load_camera_info(POOL / "camera.yaml"))
    synth, synth_layout = synthetic_frames(synthetic_camera, 4 if quick else 10, seed)
    sim_acc = accuracy(sim, TagDetector(sim_camera, sim_layout))
    synth_acc = accuracy(synth, TagDetector(synthetic_camera, synth_layout))
    total = sim_acc["tags_ge_20px"] + synth_acc["tags_ge_20px"]
    found = sim_acc["found"] + synth_acc["found"]
    sq = (sim_acc["corner_rmse_px"] ** 2 * sim_acc["found"]
          + synth_acc["corner_rmse_px"] ** 2 * synth_acc["found"])
    ms: dict[str, Any] = {}
    for width, height in RESOLUTIONS:
        if (width, height) == (1280, 720):
            frames, camera, layout = sim, sim_camera, sim_layout
        else:
            frames, (camera, layout) = sim_frames(width, height, 4 if quick else 8, seed)
        ms[f"{width}x{height}"] = timing(frames, camera, layout, roi_repeats=2 if quick else 4)
    peers = ("berth", "berth_roi", "opencv_plain", "apriltag3", "apriltag3_decimate2")
    ms_per_frame = {key: {res: ms[res][key] for res in ms if key in ms[res]}
                    for key in peers}
    track_frames, (track_camera, track_layout) = consecutive_frames(
        1280, 720, 8 if quick else 16, seed)
    tracking = tracking_timing(track_frames, track_camera, track_layout, 2 if quick else 3)
    cpu_ms_per_frame = {key: {res: ms[res][f"{key}_cpu"] for res in ms
                              if f"{key}_cpu" in ms[res]} for key in peers}
    return {
        "recall": found / total if total else float("nan"),
        "corner_rmse_px": math.sqrt(sq / found) if found else float("nan"),
        "wrong_branch_rate_by_range": {
            k: v["rate"] for k, v in _merge_branch(sim_acc["wrong_branch"],
                                                   synth_acc["wrong_branch"]).items()},
        "seed": seed,
        "calibration": calibration(quick, seed),
        "ms_per_frame": ms_per_frame,
        "cpu_ms_per_frame": cpu_ms_per_frame,
        "tracking_1280x720_15hz": tracking,
        "details": {
            "sim_1280x720": sim_acc, "synthetic_1280x720": synth_acc,
            "timing": ms, "threads": 1, "quick": quick,
            "wall_s": time.perf_counter() - started,
            # Timings are only comparable within one run: record how busy the machine was.
            "load_average_1min": {"start": load_before[0], "end": os.getloadavg()[0]},
            "cpu_count": os.cpu_count(),
            "targets": {"recall": 0.98, "corner_rmse_px": 0.3, "photos_exact": 68,
                        "intrinsics_rel_error_pct": 1.0,
                        "berth_1920x1080_over_apriltag3_decimate2": 0.5,
                        "berth_roi_ms": 3.0, "berth_1280x720_ms": 10.0,
                        "berth_1920x1080_over_apriltag3_decimate2_issue13": 0.35},
        },
    }


def render(result: dict[str, Any]) -> str:
    """Return the markdown section for a `run` result (speeds as ratios to peers)."""
    d = result["details"]
    load = d["load_average_1min"]
    sim, synth = d["sim_1280x720"], d["synthetic_1280x720"]
    lines = ["## tags: detection, calibration, speed", "",
             f"`berth bench tags` — seed {result.get('seed', '?')} (benchmark seed): "
             f"{sim['frames']} `tools.sim` renders of the pool + {synth['frames']} "
             "`tags.synthetic` fisheye scenes at 1280x720; 1-min load average "
             f"{load['start']:.2f} -> {load['end']:.2f}.", "",
             "| metric | result |", "| --- | --- |",
             f"| recall, tags >= 20 px | {result['recall']:.3f} |",
             f"| corner RMSE | {result['corner_rmse_px']:.3f} px |"]
    branch = ", ".join(f"{k} {100 * v:.1f} %" for k, v in
                       result["wrong_branch_rate_by_range"].items()
                       if v is not None and v == v)
    lines.append(f"| wrong IPPE branch (best solution) by range | {branch} |")
    cal = result["calibration"]
    if "real_checkerboard" in cal:
        c = cal["real_checkerboard"]
        rel = ", ".join(f"{k} {v:+.2f} %" for k, v in c["rel_error_pct"].items())
        lines.append(f"| real checkerboard ({c['views_used']} views) vs calib.txt | {rel}; "
                     f"RMS {c['rms_px']:.2f} px |")
    f = cal["rendered_fisheye"]
    lines.append(f"| rendered fisheye boards ({f['views_used']} views) | f "
                 f"{f['focal_rel_error_pct']:+.2f} %, RMS {f['rms_px']:.2f} px, projections "
                 f"within {f['max_projection_diff_px_0_60deg']:.1f} px over 0-60 deg |")
    ms = result["ms_per_frame"]
    cpu = result.get("cpu_ms_per_frame", {})
    lines += ["", "ms/frame, median, one thread each, same frames interleaved in one "
              "process. CPU is the thread's own time (what one core of the boat pays); wall "
              "adds the waiting a loaded machine imposes (absolute ms depend on the load "
              "above; the ratios are the figure):", "",
              "| detector | 1280x720 CPU (wall) | 1920x1080 CPU (wall) | / AprilTag 3 dec 2 "
              "at 1080p, CPU (wall) |", "| --- | --- | --- | --- |"]

    def fmt(value: Any) -> str:
        return f"{value:.1f}" if isinstance(value, int | float) else "n/a"

    def ratio(a: Any, b: Any) -> str:
        return f"{a / b:.2f}x" if isinstance(a, int | float) and b else "n/a"

    ref = ms.get("apriltag3_decimate2", {}).get("1920x1080")
    ref_cpu = cpu.get("apriltag3_decimate2", {}).get("1920x1080")
    for name, per_res in ms.items():
        c = cpu.get(name, {})
        lines.append(
            f"| {name} | {fmt(c.get('1280x720'))} ({fmt(per_res.get('1280x720'))}) | "
            f"{fmt(c.get('1920x1080'))} ({fmt(per_res.get('1920x1080'))}) | "
            f"{ratio(c.get('1920x1080'), ref_cpu)} ({ratio(per_res.get('1920x1080'), ref)}) |")
    track = result.get("tracking_1280x720_15hz")
    if track:
        lines += ["", f"ROI tracking at 1280x720, 15 Hz ({track['frames']:.0f} frames, a full "
                  f"pass on {100 * track['full_frame_share']:.1f} % of them), CPU ms: tracked "
                  f"frames {track['tracked_frame_cpu_ms']:.2f} median, full passes "
                  f"{track['full_frame_cpu_ms']:.2f}, **mean over all frames "
                  f"{track['mean_cpu_ms']:.2f}** (target 3), plain OpenCV "
                  f"{track['opencv_plain_cpu_ms']:.2f}; recall (tags >= 20 px) "
                  f"{track['recall_ge_20px']:.3f}."]
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    """Return the `berth bench tags` argument parser."""
    parser = argparse.ArgumentParser(prog="berth bench tags", description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--quick", action="store_true", help="fewer frames and views")
    parser.add_argument("--seed", type=int, default=FIRST_BENCHMARK_SEED,
                        help=f"simulator seed (default {FIRST_BENCHMARK_SEED}, a benchmark seed)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run `berth bench tags`."""
    args = build_parser().parse_args(argv)
    try:
        result = run(quick=args.quick, seed=args.seed)
    finally:
        _release_apriltag3()
    if args.json:
        json.dump(result, sys.stdout, default=float)
        sys.stdout.write("\n")
    else:
        json.dump(result, sys.stdout, indent=2, default=float)
        sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
