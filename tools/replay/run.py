"""`berth replay`: stream recorded runs through detection and estimators, score, write.

Library function `replay(config) -> ReplayResult`; the CLI verb only builds the config.
Outputs per estimator (DESIGN.md, "Stable outputs"): `estimate.tum`, `metrics.json`,
`truth.tum` (the reference used), `health.csv` (one row per camera frame) and
`estimate.mcap` (PoseWithCovarianceStamped, Odometry, /tf, Path and the tag detections,
for Foxglove; the detections in apriltag_ros's convention, so that `berth replay
estimate.mcap --detections precomputed` reads back the observations the run used).

metrics.json migration note (stable keys kept): `update_ms` is now the estimator's own
update time (its UpdateReport, as health.csv has it), no longer the wall time the
pipeline measured around the call; `update_cpu_ms` is added. `wall_s`,
`realtime_factor`, `peak_rss_mb` and `detect_ms` describe the whole replay process
(every estimator run side by side and the detection), which `process_wide` lists and
`process` repeats with the estimators that shared it. `tag_observations` counts what
this estimator was given (with several estimators each steers its own ROI detection).
`interrupted` (added) is true when a `StopRequest` (SIGINT/SIGTERM in the CLI) ended the
run early: the figures then cover the part that ran.
"""

from __future__ import annotations

import enum
import sys
import time
from collections import Counter
from collections.abc import Mapping
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from slam import (
    EstimatorConfig,
    Mode,
    Platform,
    RobustKernel,
    TagFactorKind,
    make_estimator,
)
from slam.alignment import Alignment
from slam.health import EstimatorHistory
from slam.platform import load_platform
from slam.trajectory import Trajectory, read_tum
from tags.layout import TagLayout, load_tag_layout
from tags.rig import RigConfig, load_rig
from tags.types import (
    ImageFrame,
    ImuSample,
    OdometryMeasurement,
    TagDetections,
)
from tools.bags import BagSource, BagWriter, StampSource, TopicKind, decode_image
from tools.errors import ToolError
from tools.replay.aiding import (
    KEYFRAME_EVERY_S,
    Sensor,
    check_tag_source,
    choose_fusion_for,
    gps_origin_for,
    odometry_topic,
    own_world,
)
from tools.replay.held_out import (
    check_no_truth_fused_near,
    excluded_intervals_ns,
    held_out_intervals_ns,
    refuse_smoother,
)
from tools.replay.inputs import camera_for_bag, input_file
from tools.replay.outputs import (
    SlimFrame,
    open_writers,
    out_dirs,
    record_frame,
    run_metrics,
    write_outputs,
)
from tools.replay.pipeline import FrameResult, LocalizationPipeline
from tools.replay.stream import RunStream
from tools.stop import StopRequest

__all__ = ["DetectionSource", "EstimatorRun", "ReplayConfig",
           "ReplayResult", "RoiSteering", "replay"]

# Header and bag time further apart than this are counted (`stamp_skew:<topic>`), s.
_STAMP_SKEW_WARN_S = 1.0


class DetectionSource(enum.Enum):
    """Where tag observations come from."""

    AUTO = "auto"  # berth's detector on the images if the bag has them, else precomputed
    IMAGES = "images"  # detect in the bag's images
    PRECOMPUTED = "precomputed"  # apriltag_msgs / ar_track_alvar_msgs in the bag


class RoiSteering(enum.Enum):
    """How ROI detection is steered when several estimators run side by side."""

    OWN = "own"  # one detector per estimator, steered by that estimator's prediction
    NONE = "none"  # one unsteered detection per frame, the same observations for all


@dataclass(frozen=True)
class ReplayConfig:
    """What to replay and how.

    Attributes:
        bags: the recording(s), merged by time.
        out_dir: output directory; with several estimators each gets `out_dir/NAME`.
        estimators: names from `slam.ESTIMATORS` (the first is the primary).
        world, camera, boat: files; None looks beside the first bag, then datasets/pool
            (the camera falls back to the bag's CameraInfo before datasets/pool).
        mode: online (causal) or smoother (best full-run estimate).
        tag_factor, robust_kernel: factor-graph settings.
        use_imu: fuse the IMU (False: camera-only motion prior).
        platform: water, ground or free (slam.Platform); None takes boat.yaml's
            `platform` (water when absent).
        detections: where tag observations come from.
        truth_tum: reference trajectory file; None uses `truth.tum` beside the bag, then
            the bag's truth topic.
        truth_topic: a PoseStamped/Odometry topic in the bag to score against.
        topics: topic overrides per kind (image, imu, camera_info, tags, gps, truth).
        alignment: alignment before scoring (none: the tags define the map).
        fuse_truth_segments_s: fuse truth in alternating segments of this length and
            score only the others (held-out scoring); None fuses no truth.
        corner_offset_px: pixel-centre offset of precomputed apriltag_msgs corners
            (0.5: AprilRobotics-based detectors and berth's own estimate.mcap).
        stamps: order records by header stamps (default) or by bag (receive) time;
            either way, header and bag time more than 1 s apart are counted.
        roi: ROI steering with several estimators (each its own, or none).
        max_duration_s: stop after this much bag time (None: whole bag).
        write_mcap: write estimate.mcap.
        progress: show a progress bar on stderr.
        label: added to each run's label in metrics.json (e.g. "alvar").
        fuse: sensors to fuse (None: everything the recording has).
    """

    bags: tuple[Path, ...]
    out_dir: Path | None = None
    estimators: tuple[str, ...] = ("fg",)
    world: Path | None = None
    camera: Path | None = None
    boat: Path | None = None
    mode: Mode = Mode.ONLINE
    tag_factor: TagFactorKind = TagFactorKind.CORNERS
    robust_kernel: RobustKernel = RobustKernel.CAUCHY
    use_imu: bool = True
    platform: Platform | None = None
    detections: DetectionSource = DetectionSource.AUTO
    truth_tum: Path | None = None
    truth_topic: str | None = None
    topics: Mapping[str, str] = field(default_factory=dict)
    alignment: Alignment = Alignment.NONE
    fuse_truth_segments_s: float | None = None
    corner_offset_px: float = 0.5
    stamps: StampSource = StampSource.HEADER
    roi: RoiSteering = RoiSteering.OWN
    max_duration_s: float | None = None
    write_mcap: bool = True
    progress: bool = True
    label: str = ""
    fuse: frozenset[Sensor] | None = None


@dataclass
class EstimatorRun:
    """One estimator's results from a replay (`history`: its per-frame UpdateReports)."""

    name: str
    trajectory: Trajectory
    metrics: dict[str, Any]
    out_dir: Path | None
    history: EstimatorHistory | None = None


@dataclass(frozen=True)
class ReplayResult:
    """All estimators' results, plus what was read."""

    runs: tuple[EstimatorRun, ...]
    counts: Mapping[str, int]
    wall_s: float
    duration_s: float
    interrupted: bool = False


def _truth(config: ReplayConfig, source: BagSource) -> tuple[Trajectory | None, str]:
    if config.truth_tum is not None:
        return read_tum(config.truth_tum), str(config.truth_tum)
    bag = config.bags[0]
    beside = (bag if bag.is_dir() else bag.parent) / "truth.tum"
    if config.truth_topic is None and beside.exists():
        return read_tum(beside), str(beside)
    if source.topic(TopicKind.TRUTH) is None:
        return None, ""
    stamps: list[int] = []
    poses = []
    for item in source.records(only=(TopicKind.TRUTH,)):
        stamps.append(item.stamp_ns)
        poses.append(item.record.T_map_base)  # type: ignore[union-attr]
    if not stamps:
        return None, ""
    return Trajectory.from_poses(stamps, poses), f"{bag}:{source.topic(TopicKind.TRUTH)}"


class _Progress:
    """A tqdm bar over bag seconds, with the realtime factor; silent when disabled."""

    def __init__(self, enabled: bool, duration_s: float) -> None:
        self.bar = None
        self.start_ns: int | None = None
        self.wall0 = time.perf_counter()
        self.done_s = 0.0
        if enabled:
            from tqdm import tqdm

            # disable=None: tqdm stays quiet when stderr is not a terminal (CI, pipes).
            self.bar = tqdm(total=round(duration_s, 1), unit="s", desc="replay",
                            file=sys.stderr, leave=False, disable=None,
                            bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s of bag "
                            "[{elapsed}<{remaining}{postfix}]")

    def update(self, stamp_ns: int) -> None:
        if self.bar is None:
            return
        if self.start_ns is None:
            self.start_ns = stamp_ns
        t_s = (stamp_ns - self.start_ns) * 1e-9
        if t_s - self.done_s >= 0.5:
            self.bar.update(t_s - self.done_s)
            self.done_s = t_s
            wall = time.perf_counter() - self.wall0
            self.bar.set_postfix_str(f"{t_s / max(wall, 1e-9):.1f}x realtime")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def replay(config: ReplayConfig, stop: StopRequest | None = None) -> ReplayResult:
    """Replay bags through detection and the configured estimators; score and write.

    Args:
        config: what to replay.
        stop: polled between records; once set, the part that ran is scored and
            written with `"interrupted": true` in metrics.json.

    Returns:
        Each estimator's trajectory and metrics.

    Raises:
        BagError, ConfigError, TrajectoryError, ToolError: one-line user errors.
    """
    if not config.bags:
        raise ToolError("no bag given")
    refuse_smoother(config.mode, config.fuse_truth_segments_s)
    bag = config.bags[0]
    kinds = {TopicKind.IMAGE, TopicKind.CAMERA_INFO, TopicKind.IMU, TopicKind.TAGS,
             TopicKind.GPS, TopicKind.TRUTH}
    if odometry_topic(config.bags, config.topics,
                      config.fuse is not None and Sensor.ODOM in config.fuse):
        kinds.add(TopicKind.ODOMETRY)
    topics = dict(config.topics)
    if config.truth_topic is not None:
        # Through the topic overrides, so that a topic the bag lacks is an error naming
        # the bag's topics, never a silent fall-back to whichever truth topic it has.
        if topics.get("truth", config.truth_topic) != config.truth_topic:
            raise ToolError(f"--truth-topic {config.truth_topic} and --topic "
                            f"truth={topics['truth']} disagree; give one")
        topics["truth"] = config.truth_topic
    source = BagSource(config.bags, topics=topics, kinds=kinds,
                       stamp_source=config.stamps, stamp_skew_warn_s=_STAMP_SKEW_WARN_S,
                       apriltag_corner_offset_px=config.corner_offset_px)
    fusion = choose_fusion_for(source, config.fuse, config.use_imu, str(bag))
    world_path = input_file(config.world, bag, "world.yaml")
    boat_path = input_file(config.boat, bag, "boat.yaml")
    rig: RigConfig = load_rig(boat_path)
    camera, camera_from = camera_for_bag(source, bag, config.camera)
    truth, truth_from = _truth(config, source)

    has_images = source.topic(TopicKind.IMAGE) is not None
    use_precomputed = {DetectionSource.AUTO: not has_images, DetectionSource.PRECOMPUTED: True,
                       DetectionSource.IMAGES: False}[config.detections]
    layout = TagLayout("tag36h11", {})
    if fusion.tags:
        check_tag_source(source, bag, use_precomputed)
        layout = load_tag_layout(world_path)
    use_imu = fusion.has(Sensor.IMU)
    gps_origin, gps_from = gps_origin_for(
        source, own_world(config.world, world_path, bag), fusion.tags) \
        if fusion.has(Sensor.GPS) else (None, "")

    estimator_config = EstimatorConfig(
        layout=layout, camera=camera, rig=rig, mode=config.mode, tag_factor=config.tag_factor,
        robust_kernel=config.robust_kernel, use_imu=use_imu,
        fuse_truth=config.fuse_truth_segments_s is not None,
        truth_fusion_segments_s=config.fuse_truth_segments_s, gps_origin=gps_origin,
        fuse_imu_orientation=use_imu and not fusion.tags,
        initialise_without_tags=not fusion.tags)
    estimator_config = load_platform(boat_path).apply(estimator_config, config.platform)
    estimators = {name: make_estimator(name, estimator_config) for name in config.estimators}

    detectors: dict[str, Any] = {}
    use_precomputed = use_precomputed and fusion.tags
    if fusion.tags and not use_precomputed:
        from tags.detect import TagDetector

        # One detector per estimator: each holds the ROI state its own prediction steers.
        own = config.roi is RoiSteering.OWN
        detectors = ({name: TagDetector(camera, layout) for name in estimators} if own
                     else dict.fromkeys(estimators, TagDetector(camera, layout)))
    image_topic = source.topic(TopicKind.IMAGE) or ""
    pipeline = LocalizationPipeline(
        estimators, camera, layout, rig.T_base_cam,
        (detectors if config.roi is RoiSteering.OWN else next(iter(detectors.values())))
        if detectors else None,
        decode=lambda frame: decode_image(frame, topic=image_topic, grayscale=True),
        fuse_truth=config.fuse_truth_segments_s is not None, fuse_gps=gps_origin is not None,
        fuse_odometry=fusion.has(Sensor.ODOM),
        keyframe_every_s=None if fusion.tags else KEYFRAME_EVERY_S)

    dirs = out_dirs(config)
    with ExitStack() as stack:
        # estimate.tum and health.csv grow as the run goes (tools.replay.stream); opened
        # first so that on an error they are removed last, with the folders they made.
        streams = {name: stack.enter_context(RunStream(out)) for name, out in dirs.items()}
        # Each writer is atomic: on an error it removes its partial file.
        writers = open_writers(config, dirs, stack)
        return _run(config, source, pipeline, estimators, detectors, (writers, streams),
                    dirs, truth, stop or StopRequest(),
                    use_precomputed, use_imu,
                    {"world": str(world_path) if fusion.tags else "", "truth": truth_from,
                     "camera": camera_from, "boat": str(boat_path), "gps_origin": gps_from,
                     "fused": ",".join(sorted(s.value for s in fusion.sensors))},
                    estimator_config.lag_s)


def _run(
    config: ReplayConfig, source: BagSource, pipeline: LocalizationPipeline,
    estimators: Mapping[str, Any], detectors: Mapping[str, Any],
    outputs: tuple[Mapping[str, BagWriter], Mapping[str, RunStream]],
    dirs: Mapping[str, Path], truth: Trajectory | None, stop: StopRequest,
    use_precomputed: bool,
    use_imu: bool, inputs: Mapping[str, str], lag_s: float,
) -> ReplayResult:
    """Stream the records, then score and write each estimator (see `replay`)."""
    bag = config.bags[0]
    writers, streams = outputs
    duration_s = source.inventory.duration_s
    if config.max_duration_s is not None:
        duration_s = min(duration_s, config.max_duration_s)
    progress = _Progress(config.progress, duration_s)
    stop_ns: int | None = None
    frames: list[SlimFrame] = []
    first_ns = last_ns = None
    wall0 = time.perf_counter()
    try:
        for item in source.records():
            if stop.signum is not None:
                break
            if first_ns is None:
                # Bag stamps, not the bag's index times, define the replay window.
                first_ns = item.stamp_ns
                if config.max_duration_s is not None:
                    stop_ns = first_ns + int(config.max_duration_s * 1e9)
            if stop_ns is not None and item.stamp_ns > stop_ns:
                break
            last_ns = item.stamp_ns
            record = item.record
            result: FrameResult | None = None
            if isinstance(record, ImuSample):
                result = pipeline.on_imu(record)
            elif isinstance(record, OdometryMeasurement):
                result = pipeline.on_odometry(record)
            elif isinstance(record, ImageFrame):
                if not use_precomputed:
                    result = pipeline.on_image(record)
            elif isinstance(record, TagDetections):
                if use_precomputed:
                    result = pipeline.on_detections(record)
            elif item.kind is TopicKind.TRUTH:
                pipeline.on_truth(record)  # type: ignore[arg-type]
            elif item.kind is TopicKind.GPS:
                result = pipeline.on_gps(record)  # type: ignore[arg-type]
            if result is not None:
                record_frame(result, frames, writers, streams)
            progress.update(item.stamp_ns)
        last = pipeline.finish()
        if last is not None:
            record_frame(last, frames, writers, streams)
    finally:
        progress.close()
    wall_s = time.perf_counter() - wall0
    counts = Counter(pipeline.counts)
    for key, value in source.stats.items():
        if not key.startswith(("read:", "yielded:")):
            counts[key] += value
    bag_duration_s = ((last_ns - first_ns) * 1e-9) if first_ns is not None and last_ns else 0.0

    trajectories = {}
    for name, estimator in estimators.items():
        trajectory = estimator.finish()
        if len(trajectory) == 0:
            raise ToolError(f"{bag}: estimator {name} produced no pose "
                            f"({counts['tag_observations']} tag observations in "
                            f"{counts['frames']} frames)")
        trajectories[name] = trajectory
    # A run that fused truth is scored only inside the held-out segments, every estimator
    # on the same ones so that their figures compare (tools.replay.held_out).
    excluded = (_held_out_exclusions(config.fuse_truth_segments_s, lag_s, estimators,
                                     trajectories)
                if config.fuse_truth_segments_s is not None else None)
    runs = []
    for name, estimator in estimators.items():
        trajectory = trajectories[name]
        estimator_counts = Counter(counts)
        estimator_counts["tag_observations"] = pipeline.tag_observations[name]
        detector = detectors.get(name)
        if detector is not None:
            for key, value in detector.stats.items():
                estimator_counts[f"detector:{key}"] += value
        metrics = run_metrics(name, config, estimator, frames, estimator_counts, wall_s,
                           bag_duration_s, trajectory, truth, excluded)
        metrics.update(inputs, bag=[str(b) for b in config.bags],
                       detections="precomputed" if use_precomputed else "images",
                       use_imu=use_imu, stamps=config.stamps.value,
                       roi=config.roi.value if len(estimators) > 1 else "own",
                       interrupted=stop.signum is not None,
                       label=f"{name} ({config.mode.value}"
                             f"{', ' + config.label if config.label else ''})")
        out = dirs.get(name)
        if out is not None:
            streams[name].close()
            write_outputs(out, name, trajectory, metrics, truth, estimator, writers.get(name))
        runs.append(EstimatorRun(name, trajectory, metrics, out, estimator.history))
    return ReplayResult(tuple(runs), dict(counts), wall_s, bag_duration_s,
                        interrupted=stop.signum is not None)


def _held_out_exclusions(segment_s: float, lag_s: float, estimators: Mapping[str, Any],
                         trajectories: Mapping[str, Trajectory]) -> list[tuple[int, int]]:
    """Return the stamp intervals not scored; check no estimator fused truth in the rest."""
    starts = [s for e in estimators.values()
              if (s := getattr(e, "truth_segments_start_ns", None)) is not None]
    first_ns = min(int(t.stamps_ns[0]) for t in trajectories.values())
    last_ns = max(int(t.stamps_ns[-1]) for t in trajectories.values())
    start_ns = min(starts) if starts else first_ns
    scored = held_out_intervals_ns(start_ns, last_ns, segment_s, lag_s)
    for estimator in estimators.values():
        check_no_truth_fused_near(getattr(estimator, "fused_truth_stamps_ns", ()), scored,
                                  lag_s)
    return excluded_intervals_ns(scored, min(first_ns, start_ns), last_ns)
