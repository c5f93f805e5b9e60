"""What `berth replay` writes for each estimator: metrics.json, the run folder, estimate.mcap.

`tools.replay.run` streams the bag and calls these as frames and estimators finish.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from slam import RejectReason
from slam.evaluation import evaluate
from slam.trajectory import Trajectory
from tags.types import StateEstimate, TagCornerDetection, TagDetections
from tools.bags import BagWriter
from tools.procstat import peak_rss_mb
from tools.replay.pipeline import FrameResult
from tools.replay.stream import RunStream

if TYPE_CHECKING:
    from tools.replay.run import ReplayConfig

__all__ = ["PROCESS_WIDE_KEYS", "SlimFrame", "latency_stats", "open_writers", "out_dirs",
           "record_frame", "run_metrics", "slim_frame", "write_frame", "write_outputs"]

PROCESS_WIDE_KEYS = ("wall_s", "realtime_factor", "peak_rss_mb", "detect_ms")
"""metrics.json keys measured over the whole replay process, not one estimator."""


def latency_stats(values: Sequence[float]) -> dict[str, float]:
    if not values:
        return {"median": math.nan, "p99": math.nan, "max": math.nan}
    arr = np.asarray(values, dtype=float)
    return {"median": float(np.median(arr)), "p99": float(np.percentile(arr, 99)),
            "max": float(np.max(arr))}


def record_frame(result: FrameResult, frames: list[SlimFrame],
                  writers: Mapping[str, BagWriter], streams: Mapping[str, RunStream]) -> None:
    frames.append(slim_frame(result))
    for name, stream in streams.items():
        report = result.reports.get(name)
        if report is not None:
            stream.write(report)
    for name, writer in writers.items():
        write_frame(writer, result, name)


@dataclass(frozen=True)
class SlimFrame:
    stamp_ns: int
    detect_ms: float


def slim_frame(result: FrameResult) -> SlimFrame:
    # Keep per-frame numbers only: observations and images would grow without bound.
    return SlimFrame(result.stamp_ns, result.detect_ms)


def out_dirs(config: ReplayConfig) -> dict[str, Path]:
    if config.out_dir is None:
        return {}
    if len(config.estimators) == 1:
        return {config.estimators[0]: config.out_dir}
    return {name: config.out_dir / name for name in config.estimators}


def open_writers(config: ReplayConfig, out_dirs: Mapping[str, Path],
                  stack: ExitStack) -> dict[str, BagWriter]:
    writers: dict[str, BagWriter] = {}
    if not config.write_mcap:
        return writers
    for name, out in out_dirs.items():
        out.mkdir(parents=True, exist_ok=True)
        writers[name] = stack.enter_context(BagWriter(out / "estimate.mcap", overwrite=True))
    return writers


def write_frame(writer: BagWriter, result: FrameResult, name: str) -> None:
    report: Any = result.reports.get(name)
    estimate: StateEstimate | None = getattr(report, "estimate", None)
    if estimate is not None:
        writer.write_pose_with_covariance("/berth/pose", estimate)
        writer.write_odometry("/berth/odom", estimate)
        writer.write_tf(estimate.stamp_ns, [("map", "base_link", estimate.T_map_base)])
    observations = result.observations_by_estimator.get(name, ())
    if observations:
        corners = tuple(TagCornerDetection(o.tag_id, o.corners_px, hamming=o.hamming,
                                           decision_margin=o.decision_margin)
                        for o in observations if o.corners_measured)
        if corners:
            writer.write_apriltag_detections(
                "/berth/tag_detections", TagDetections(result.stamp_ns, corners=corners,
                                                       frame_id="csi_cam_0_optical"))


def run_metrics(
    name: str, config: ReplayConfig, estimator: Any, frames: Sequence[SlimFrame],
    counts: Mapping[str, int], wall_s: float, duration_s: float, trajectory: Trajectory,
    truth: Trajectory | None, fused: list[tuple[int, int]] | None,
) -> dict[str, Any]:
    history = estimator.history
    rejected = history.rejected_counts()
    reinitialised = [int(s) for s in history.reinitialisation_stamps_ns()]
    realtime_factor = duration_s / wall_s if wall_s > 0 else math.inf
    peak_rss = peak_rss_mb()
    metrics: dict[str, Any] = {
        "estimator": name,
        "mode": config.mode.value,
        "tag_factor": config.tag_factor.value if name == "fg" else None,
        "robust_kernel": config.robust_kernel.value if name == "fg" else None,
        "frames": int(counts.get("frames", 0)),
        "imu_samples": int(counts.get("imu_samples", 0)),
        "tag_observations": int(counts.get("tag_observations", 0)),
        "observations_accepted": int(history.accepted_total()),
        "observations_rejected": int(sum(rejected.values())),
        "rejected_by_reason": rejected,
        "lost_fraction": float(history.lost_fraction()),
        "reinitialisations": {"count": len(reinitialised), "stamps_ns": reinitialised},
        "duration_s": duration_s,
        "wall_s": wall_s,
        "realtime_factor": realtime_factor,
        # The estimator's own clock (its UpdateReport), not the pipeline's around it.
        "update_ms": latency_stats(list(history.update_ms())),
        "update_cpu_ms": latency_stats([v for v in history.update_cpu_ms() if math.isfinite(v)]),
        "detect_ms": latency_stats([f.detect_ms for f in frames if f.detect_ms > 0]),
        "peak_rss_mb": peak_rss,
        "process_wide": list(PROCESS_WIDE_KEYS),
        "process": {"estimators": list(config.estimators), "wall_s": wall_s,
                    "realtime_factor": realtime_factor, "peak_rss_mb": peak_rss,
                    "detect_passes": int(counts.get("detect_passes", 0))},
        "stamp_skew_over_1s": {k.partition(":")[2]: v for k, v in counts.items()
                               if k.startswith("stamp_skew:")},
        "skipped": {k: v for k, v in counts.items()
                    if k not in ("frames", "imu_samples", "tag_observations", "detect_passes")
                    and not k.startswith("stamp_skew:")},
    }
    if truth is None:
        metrics["matched_poses"] = 0
        return metrics
    evaluation = evaluate(trajectory, truth, alignment=config.alignment,
                          fused_intervals_ns=fused)
    metrics.update(evaluation.as_dict())
    metrics["duration_s"] = duration_s
    return metrics


def write_outputs(out: Path, name: str, trajectory: Trajectory, metrics: Mapping[str, Any],
                   truth: Trajectory | None, estimator: Any, writer: BagWriter | None) -> None:
    from tools.report.rundir import Health, write_run_dir

    history = list(estimator.history)
    stamps = np.array([r.stamp_ns for r in history], dtype=np.int64)
    health = Health(
        t_s=np.asarray(stamps, dtype=np.float64) * 1e-9,
        accepted=np.array([r.accepted for r in history], dtype=np.int64),
        rejected=np.array([r.rejected_total for r in history], dtype=np.int64),
        rejected_flip=np.array([dict(r.rejected).get(RejectReason.FLIP_BRANCH, 0)
                                for r in history], dtype=np.int64),
        lost=np.array([r.lost for r in history], dtype=bool),
        update_ms=np.array([r.update_ms for r in history], dtype=float),
        reinitialised=np.array([r.reinitialised for r in history], dtype=bool),
    )
    if writer is not None:
        step = max(1, len(trajectory) // 2000)
        poses = [(int(trajectory.stamps_ns[i]), trajectory.pose(i))
                 for i in range(0, len(trajectory), step)]
        writer.write_path("/berth/path", int(trajectory.stamps_ns[-1]), poses)
    write_run_dir(out, trajectory, metrics, truth=truth, health=health)
    del name
