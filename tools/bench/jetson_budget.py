"""Per-camera-frame compute budget of the live loop on one core, and its Jetson estimate.

    python -m tools.bench.jetson_budget --json [--quick]

Replays the embedded docking run (`datasets/pool_docking/run.bag`, 1280x720 JPEG at 15 Hz,
IMU at its own rate) through the same objects the live runner uses, on one thread, and
times per camera frame with this thread's CPU clock: the JPEG decode, the tag detector
(ROI tracking steered by the estimator's prediction, as live), the estimator update
(`add_tags` plus the `add_imu` calls since the previous frame) and one controller step
on the new estimate. The sum is the per-frame budget here; times `JETSON_RATIO` it is the
estimate for the boat's Jetson. Live latency (queues, I/O) is measured elsewhere.

Why 5x: the Jetson Xavier NX's Carmel cores (ARMv8.2, 1.9 GHz) run single-threaded
integer and Python code about 4-5x slower than one core of this x86 machine, and
OpenCV/numpy kernels vectorise to 128-bit NEON instead of 256-bit AVX2; the Orin Nano's
Cortex-A78AE (1.5 GHz) is nearer 3-4x. The issue's ~5x is the conservative (Xavier NX)
figure; the target is 13 ms here, ~66 ms there: a 15 Hz camera with headroom.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
RUN = ROOT / "datasets" / "pool_docking"
JETSON_RATIO = 5.0
BUDGET_MS = 13.0
STAGES = ("decode", "detect", "estimator", "controller")


def _stats(values: Sequence[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float) * 1000.0
    if a.size == 0:
        return {"median": math.nan, "p95": math.nan, "mean": math.nan, "max": math.nan}
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "mean": float(a.mean()), "max": float(a.max())}


def run(quick: bool = False, estimator: str = "fg") -> dict[str, Any]:
    """Time decode + detect + estimator update + controller per camera frame."""
    import cv2

    from control.controllers import make_controller
    from control.state import PlanarState
    from planning.planners import plan_path
    from planning.world import load_world
    from slam.config import EstimatorConfig
    from slam.estimator import make_estimator
    from tags.camera import CameraModel
    from tags.camera_yaml import load_camera_info
    from tags.detect import TagDetector
    from tags.frames import pose3_to_pose2d
    from tags.layout import load_tag_layout
    from tags.rig import load_rig
    from tags.types import ImageFrame, ImuSample
    from tools.bags import BagSource, TopicKind, decode_image

    cv2.setNumThreads(1)
    load_before = os.getloadavg()
    started = time.perf_counter()
    layout = load_tag_layout(RUN / "world.yaml")
    world = load_world(RUN / "world.yaml")
    rig = load_rig(RUN / "boat.yaml")
    camera = CameraModel(load_camera_info(RUN / "camera.yaml"))
    estimator_obj = make_estimator(estimator, EstimatorConfig(layout=layout, camera=camera,
                                                              rig=rig))
    detector = TagDetector(camera, layout)
    _ = detector.views  # built once before the first frame on the boat too
    controller = make_controller("path-following")
    source = BagSource([RUN / "run.bag"], kinds={TopicKind.IMAGE, TopicKind.IMU})
    topic = source.topic(TopicKind.IMAGE) or ""
    max_frames = 120 if quick else 10**9
    times: dict[str, list[float]] = {k: [] for k in (*STAGES, "total")}
    path = None
    imu_cpu = 0.0
    frames = observations = 0
    for item in source.records():
        record = item.record
        if isinstance(record, ImuSample):
            start = time.thread_time()
            estimator_obj.add_imu(record)
            imu_cpu += time.thread_time() - start
            continue
        if not isinstance(record, ImageFrame):
            continue
        t0 = time.thread_time()
        image = decode_image(record, topic=topic, grayscale=True)
        t1 = time.thread_time()
        latest = estimator_obj.latest()
        predicted = (None if latest is None or latest.lost
                     else latest.T_map_base.compose(rig.T_base_cam))
        found = detector.detect(image, record.stamp_ns, predicted)
        t2 = time.thread_time()
        estimator_obj.add_tags(record.stamp_ns, found)
        t3 = time.thread_time()
        latest = estimator_obj.latest()
        if latest is not None and path is None:
            # The planner runs once (and on demand), not per frame: outside the budget.
            path = plan_path(world, pose3_to_pose2d(latest.T_map_base))
        t4 = time.thread_time()
        if latest is not None and path is not None:
            x, y, heading = pose3_to_pose2d(latest.T_map_base)
            controller.compute(PlanarState(x, y, heading), path)
        t5 = time.thread_time()
        for stage, value in zip(STAGES, (t1 - t0, t2 - t1, t3 - t2 + imu_cpu, t5 - t4)):
            times[stage].append(value)
        times["total"].append(t1 - t0 + t2 - t1 + t3 - t2 + imu_cpu + t5 - t4)
        imu_cpu = 0.0
        frames += 1
        observations += len(found)
        if frames >= max_frames:
            break
    total = _stats(times["total"])
    return {
        "input": str(RUN.relative_to(ROOT) / "run.bag"), "estimator": estimator,
        "frames": frames, "tag_observations": observations,
        "resolution": list(camera.size), "quick": quick,
        "per_frame_cpu_ms": {stage: _stats(times[stage]) for stage in (*STAGES, "total")},
        "detector_stats": {k: int(v) for k, v in detector.stats.items()},
        "jetson_ratio": JETSON_RATIO,
        "jetson_estimate_ms": {k: v * JETSON_RATIO for k, v in total.items()},
        "budget_ms_here": BUDGET_MS,
        "within_budget_median": total["median"] <= BUDGET_MS,
        "threads": 1, "clock": "thread CPU time (time.thread_time)",
        "wall_s": time.perf_counter() - started,
        "load_average_1min": {"start": load_before[0], "end": os.getloadavg()[0]},
    }


def render(result: dict[str, Any]) -> str:
    """Return the markdown section for BENCHMARKS.md."""
    per = result["per_frame_cpu_ms"]
    lines = [
        "## Jetson budget: per camera frame, one core",
        "",
        f"`python -m tools.bench.jetson_budget --json` ({result['frames']} frames of "
        f"{result['input']}, {result['resolution'][0]}x{result['resolution'][1]}, estimator "
        f"{result['estimator']}; thread CPU time; load "
        f"{result['load_average_1min']['start']:.1f})",
        "",
        "| stage | median ms | p95 ms | mean ms | max ms |",
        "|---|---|---|---|---|",
    ]
    for stage in (*STAGES, "total"):
        s = per[stage]
        lines.append(f"| {stage} | {s['median']:.2f} | {s['p95']:.2f} | {s['mean']:.2f} | "
                     f"{s['max']:.2f} |")
    j = result["jetson_estimate_ms"]
    lines += ["", f"Jetson estimate (x{result['jetson_ratio']:.0f}, Xavier NX Carmel; Orin "
              f"Nano ~x3-4): median {j['median']:.0f} ms, p95 {j['p95']:.0f} ms per frame "
              f"(15 Hz leaves 66 ms); target here {result['budget_ms_here']:.0f} ms."]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the budget; print JSON (`--json`) or markdown."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--quick", action="store_true", help="first 120 frames only")
    parser.add_argument("--estimator", default="fg", help="fg, ekf or pnp")
    args = parser.parse_args(argv)
    result = run(quick=args.quick, estimator=args.estimator)
    sys.stdout.write(json.dumps(result) + "\n" if args.json else render(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
