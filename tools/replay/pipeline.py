"""The localization pipeline that replay, the live runner and the simulator share.

Records go in (IMU samples, images, precomputed detections, GPS fixes, truth poses) and
StateEstimates come out; only the source and the sink differ between uses. The pipeline
owns no I/O: it decodes, detects, and feeds the estimator, counting what it skips.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from tags.camera import CameraModel
from tags.errors import BerthError
from tags.layout import TagLayout
from tags.types import (
    GpsFix,
    Image,
    ImageFrame,
    ImuSample,
    Pose3,
    StateEstimate,
    TagDetections,
    TagObservation,
    TruthPose,
)
from tools.replay.precomputed import observations_from_detections

__all__ = ["Detector", "FrameResult", "LocalizationPipeline", "PipelineEstimator"]


class PipelineEstimator(Protocol):
    """What the pipeline needs of an estimator (slam's estimators all provide it)."""

    def add_imu(self, sample: ImuSample) -> None: ...
    def add_tags(self, stamp_ns: int, observations: Sequence[TagObservation]) -> object: ...
    def add_gps(self, fix: GpsFix) -> None: ...
    def add_truth(self, truth: TruthPose) -> None: ...
    def latest(self) -> StateEstimate | None: ...


class Detector(Protocol):
    """What the pipeline needs of a tag detector (tags.detect.TagDetector provides it)."""

    def detect(self, image: Image, stamp_ns: int,
               T_map_cam_predicted: Pose3 | None = None) -> list[TagObservation]: ...


@dataclass(frozen=True)
class FrameResult:
    """What one camera frame did.

    Attributes:
        stamp_ns: frame time, ns.
        observations: tags observed in the frame.
        detect_ms: wall time of decoding and detection, ms (0 for precomputed detections).
        update_ms: wall time of each estimator's update, ms, by estimator name.
        reports: what each estimator's `add_tags` returned (its UpdateReport), by name.
    """

    stamp_ns: int
    observations: tuple[TagObservation, ...]
    detect_ms: float
    update_ms: Mapping[str, float]
    reports: Mapping[str, object]


class LocalizationPipeline:
    """Feed sensor records to estimators, detecting tags in images once on the way.

    Several estimators can run side by side on the same detections (the demo compares
    fg, ekf and pnp in one pass); the first one's prediction steers ROI detection.

    Args:
        estimators: name -> anything with the slam Estimator interface (add_imu,
            add_tags, add_gps, add_truth, latest); the first is the primary.
        camera: the lens model for detection and precomputed detections.
        layout: the known tags.
        T_base_cam: camera optical frame in base_link (for ROI prediction).
        detector: object with `detect(image, stamp_ns, T_map_cam_predicted)`; None when
            only precomputed detections will arrive.
        decode: image decoder (raises BerthError for undecodable data).
        fuse_truth: pass truth poses to the estimator (offline smoothing) or not.
        fuse_gps: pass GPS fixes to the estimator.
        corner_offset_px: offset of precomputed apriltag_msgs corners (see precomputed).
    """

    def __init__(
        self, estimators: Mapping[str, PipelineEstimator], camera: CameraModel, layout: TagLayout,
        T_base_cam: Pose3, detector: Detector | None,
        decode: Callable[[ImageFrame], Image] | None = None,
        fuse_truth: bool = False, fuse_gps: bool = False, corner_offset_px: float = 0.5,
    ) -> None:
        if not estimators:
            raise ValueError("the pipeline needs at least one estimator")
        self.estimators = dict(estimators)
        self.primary = next(iter(self.estimators.values()))
        self.camera = camera
        self.layout = layout
        self.T_base_cam = T_base_cam
        self.detector = detector
        self.decode = decode
        self.fuse_truth = fuse_truth
        self.fuse_gps = fuse_gps
        self.corner_offset_px = corner_offset_px
        self.counts: Counter[str] = Counter()

    def on_imu(self, sample: ImuSample) -> None:
        """Pass an IMU sample on, skipping non-finite ones."""
        if not (np.all(np.isfinite(sample.accel_mps2)) and np.all(np.isfinite(sample.gyro_radps))):
            self.counts["imu_nonfinite"] += 1
            return
        self.counts["imu_samples"] += 1
        for estimator in self.estimators.values():
            estimator.add_imu(sample)

    def on_gps(self, fix: GpsFix) -> None:
        """Pass a GPS fix on when GPS fusion is enabled."""
        self.counts["gps_fixes"] += 1
        if self.fuse_gps:
            for estimator in self.estimators.values():
                estimator.add_gps(fix)

    def on_truth(self, truth: TruthPose) -> None:
        """Pass a truth pose on when truth fusion is enabled."""
        self.counts["truth_poses"] += 1
        if self.fuse_truth:
            for estimator in self.estimators.values():
                estimator.add_truth(truth)

    def predicted_T_map_cam(self) -> Pose3 | None:
        """Return where the camera should be now, from the latest estimate (or None)."""
        latest = self.primary.latest()
        if latest is None or latest.lost:
            return None
        return latest.T_map_base.compose(self.T_base_cam)

    def on_image(self, frame: ImageFrame) -> FrameResult | None:
        """Decode, detect and update; None (counted) when the image cannot be decoded."""
        if self.detector is None:
            self.counts["images_ignored"] += 1
            return None
        start = time.perf_counter()
        try:
            image = frame.image if frame.image is not None else self._decode(frame)
        except BerthError:
            self.counts["images_undecodable"] += 1
            return None
        observations = self.detector.detect(image, frame.stamp_ns, self.predicted_T_map_cam())
        detect_ms = (time.perf_counter() - start) * 1e3
        return self._update(frame.stamp_ns, observations, detect_ms)

    def on_detections(self, detections: TagDetections) -> FrameResult:
        """Update from detections carried in the bag."""
        observations = observations_from_detections(
            detections, self.layout, self.camera, self.corner_offset_px, self.counts)
        return self._update(detections.stamp_ns, observations, 0.0)

    def on_observations(self, stamp_ns: int, observations: Sequence[TagObservation]
                        ) -> FrameResult:
        """Update from tag observations made elsewhere (the closed loop's fast camera)."""
        return self._update(stamp_ns, observations, 0.0)

    def _decode(self, frame: ImageFrame) -> Image:
        if self.decode is None:
            raise BerthError("no image decoder configured")
        return self.decode(frame)

    def _update(self, stamp_ns: int, observations: Sequence[TagObservation],
                detect_ms: float) -> FrameResult:
        self.counts["frames"] += 1
        self.counts["tag_observations"] += len(observations)
        update_ms: dict[str, float] = {}
        reports: dict[str, object] = {}
        for name, estimator in self.estimators.items():
            start = time.perf_counter()
            reports[name] = estimator.add_tags(stamp_ns, observations)
            update_ms[name] = (time.perf_counter() - start) * 1e3
        return FrameResult(stamp_ns, tuple(observations), detect_ms, update_ms, reports)
