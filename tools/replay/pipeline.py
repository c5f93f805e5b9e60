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

from slam.estimator import Estimator
from slam.health import UpdateReport
from tags.camera import CameraModel
from tags.errors import BerthError
from tags.layout import TagLayout
from tags.types import (
    GpsFix,
    Image,
    ImageFrame,
    ImuSample,
    OdometryMeasurement,
    Pose3,
    TagDetections,
    TagObservation,
    TruthPose,
    all_finite,
)
from tools.replay.precomputed import observations_from_detections

__all__ = ["Detector", "FrameResult", "LocalizationPipeline"]


class Detector(Protocol):
    """What the pipeline needs of a tag detector (tags.detect.TagDetector provides it)."""

    def detect(self, image: Image, stamp_ns: int,
               T_map_cam_predicted: Pose3 | None = None) -> list[TagObservation]: ...


@dataclass(frozen=True)
class FrameResult:
    """What one camera frame did.

    Attributes:
        stamp_ns: frame time, ns.
        observations_by_estimator: the tags each estimator was given, by estimator name
            (they differ when each estimator's own prediction steers ROI detection).
        detect_ms: wall time of decoding and every detection pass of the frame, ms (0 for
            precomputed detections).
        update_ms: each estimator's own update time (its UpdateReport's), ms, by name.
        reports: what each estimator's `add_tags` returned (its UpdateReport), by name.
    """

    stamp_ns: int
    observations_by_estimator: Mapping[str, tuple[TagObservation, ...]]
    detect_ms: float
    update_ms: Mapping[str, float]
    reports: Mapping[str, UpdateReport]

    @property
    def observations(self) -> tuple[TagObservation, ...]:
        """Return the primary (first) estimator's observations."""
        return next(iter(self.observations_by_estimator.values()), ())


class LocalizationPipeline:
    """Feed sensor records to estimators, detecting tags in images on the way.

    Several estimators can run side by side (the demo compares fg, ekf and pnp in one
    pass). For a fair comparison no estimator sees detections steered by another's
    prediction: given one detector per estimator, each is steered by that estimator's
    own prediction (the cost is one detection per estimator and frame); given a single
    detector with several estimators, it runs once per frame unsteered and all get the
    same observations. One estimator with one detector is steered by its prediction.

    Args:
        estimators: name -> a `slam.Estimator`; the first is the primary.
        camera: the lens model for precomputed detections.
        layout: the known tags.
        T_base_cam: camera optical frame in base_link (for ROI prediction).
        detector: a detector (`detect(image, stamp_ns, T_map_cam_predicted)`), or one per
            estimator name (each holds its own ROI state); None when only precomputed
            detections will arrive.
        decode: image decoder (raises BerthError for undecodable data).
        fuse_truth: pass truth poses to the estimator (offline smoothing) or not.
        fuse_gps: pass GPS fixes to the estimator.
        fuse_odometry: pass odometry messages to the estimators.
        keyframe_every_s: with no camera, make a keyframe (an update with no tags) at
            least this often from the IMU / odometry / GPS stream, and at every fix;
            None when camera frames make the keyframes.

    Raises:
        ValueError: no estimator, or a detector mapping that does not name each estimator.
    """

    def __init__(
        self, estimators: Mapping[str, Estimator], camera: CameraModel, layout: TagLayout,
        T_base_cam: Pose3, detector: Detector | Mapping[str, Detector] | None,
        decode: Callable[[ImageFrame], Image] | None = None,
        fuse_truth: bool = False, fuse_gps: bool = False,
        fuse_odometry: bool = False, keyframe_every_s: float | None = None,
    ) -> None:
        if not estimators:
            raise ValueError("the pipeline needs at least one estimator")
        self.estimators = dict(estimators)
        self.primary = next(iter(self.estimators.values()))
        self.camera = camera
        self.layout = layout
        self.T_base_cam = T_base_cam
        self.detectors: dict[str, Detector] | None = None
        self.shared_detector: Detector | None = None
        if isinstance(detector, Mapping):
            if set(detector) != set(self.estimators):
                raise ValueError(f"detectors for {sorted(detector)}, estimators "
                                 f"{sorted(self.estimators)}")
            self.detectors = dict(detector)
        else:
            self.shared_detector = detector
        self.decode = decode
        self.fuse_truth = fuse_truth
        self.fuse_gps = fuse_gps
        self.fuse_odometry = fuse_odometry
        self.keyframe_every_ns = None if keyframe_every_s is None else int(keyframe_every_s * 1e9)
        self._keyframe_ns: int | None = None
        self._sensor_ns: int | None = None
        self.counts: Counter[str] = Counter()
        self.tag_observations: Counter[str] = Counter()
        """Observations given to each estimator, by name."""

    @property
    def has_detector(self) -> bool:
        """True when images can be detected in."""
        return self.detectors is not None or self.shared_detector is not None

    def on_imu(self, sample: ImuSample) -> FrameResult | None:
        """Pass an IMU sample on, skipping non-finite ones (a keyframe when camera-less)."""
        if not all_finite(sample.accel_mps2, sample.gyro_radps):
            self.counts["imu_nonfinite"] += 1
            return None
        self.counts["imu_samples"] += 1
        for estimator in self.estimators.values():
            estimator.add_imu(sample)
        return self._keyframe_if_due(sample.stamp_ns)

    def on_gps(self, fix: GpsFix) -> FrameResult | None:
        """Pass a GPS fix on when GPS fusion is enabled (a keyframe when camera-less)."""
        self.counts["gps_fixes"] += 1
        if self.fuse_gps:
            for estimator in self.estimators.values():
                estimator.add_gps(fix)
            return self._keyframe_if_due(fix.stamp_ns, force=True)
        return None

    def on_odometry(self, measurement: OdometryMeasurement) -> FrameResult | None:
        """Pass an odometry message on when odometry fusion is enabled."""
        self.counts["odometry_messages"] += 1
        if not self.fuse_odometry:
            return None
        for estimator in self.estimators.values():
            estimator.add_odometry(measurement)
        return self._keyframe_if_due(measurement.stamp_ns)

    def finish(self) -> FrameResult | None:
        """Make a last camera-less keyframe at the last sensor stamp, if one is due."""
        if self._sensor_ns is None:
            return None
        return self._keyframe_if_due(self._sensor_ns, force=True)

    def _keyframe_if_due(self, stamp_ns: int, force: bool = False) -> FrameResult | None:
        # Without a camera, keyframes come from the sensor stream itself.
        if self.keyframe_every_ns is None:
            return None
        self._sensor_ns = stamp_ns
        last = self._keyframe_ns
        if last is not None and (stamp_ns <= last or
                                 (not force and stamp_ns - last < self.keyframe_every_ns)):
            return None
        self._keyframe_ns = stamp_ns
        return self._update(stamp_ns, dict.fromkeys(self.estimators, ()), 0.0)

    def on_truth(self, truth: TruthPose) -> None:
        """Pass a truth pose on when truth fusion is enabled."""
        self.counts["truth_poses"] += 1
        if self.fuse_truth:
            for estimator in self.estimators.values():
                estimator.add_truth(truth)

    def predicted_T_map_cam(self, name: str | None = None) -> Pose3 | None:
        """Return where an estimator (default: the primary) puts the camera now, or None."""
        estimator = self.primary if name is None else self.estimators[name]
        latest = estimator.latest()
        if latest is None or latest.lost:
            return None
        return latest.T_map_base.compose(self.T_base_cam)

    def on_image(self, frame: ImageFrame) -> FrameResult | None:
        """Decode, detect and update; None (counted) when the image cannot be decoded."""
        if not self.has_detector:
            self.counts["images_ignored"] += 1
            return None
        start = time.perf_counter()
        try:
            image = frame.image if frame.image is not None else self._decode(frame)
        except BerthError:
            self.counts["images_undecodable"] += 1
            return None
        if self.detectors is not None:
            # Each estimator's own prediction steers its own detector.
            per_estimator = {
                name: tuple(detector.detect(image, frame.stamp_ns, self.predicted_T_map_cam(name)))
                for name, detector in self.detectors.items()}
            self.counts["detect_passes"] += len(per_estimator)
        else:
            assert self.shared_detector is not None
            # Steer only a lone estimator: with several, no one's prediction is privileged.
            prediction = self.predicted_T_map_cam() if len(self.estimators) == 1 else None
            shared = tuple(self.shared_detector.detect(image, frame.stamp_ns, prediction))
            per_estimator = dict.fromkeys(self.estimators, shared)
            self.counts["detect_passes"] += 1
        detect_ms = (time.perf_counter() - start) * 1e3
        return self._update(frame.stamp_ns, per_estimator, detect_ms)

    def on_detections(self, detections: TagDetections) -> FrameResult:
        """Update from detections carried in the bag (the same for every estimator)."""
        observations = tuple(observations_from_detections(
            detections, self.layout, self.camera, self.counts))
        return self._update(detections.stamp_ns, dict.fromkeys(self.estimators, observations),
                            0.0)

    def on_observations(self, stamp_ns: int, observations: Sequence[TagObservation]
                        ) -> FrameResult:
        """Update from tag observations made elsewhere (the closed loop's fast camera)."""
        return self._update(stamp_ns, dict.fromkeys(self.estimators, tuple(observations)), 0.0)

    def _decode(self, frame: ImageFrame) -> Image:
        if self.decode is None:
            raise BerthError("no image decoder configured")
        return self.decode(frame)

    def _update(self, stamp_ns: int,
                observations: Mapping[str, tuple[TagObservation, ...]],
                detect_ms: float) -> FrameResult:
        self.counts["frames"] += 1
        self.counts["tag_observations"] += len(next(iter(observations.values())))
        update_ms: dict[str, float] = {}
        reports: dict[str, UpdateReport] = {}
        for name, estimator in self.estimators.items():
            self.tag_observations[name] += len(observations[name])
            start = time.perf_counter()
            report = estimator.add_tags(stamp_ns, observations[name])
            wall_ms = (time.perf_counter() - start) * 1e3
            reports[name] = report
            # The estimator's own clock, which leaves out the pipeline's bookkeeping; the
            # wall time around the call stands in for estimators that report none.
            own_ms = getattr(report, "update_ms", None)
            update_ms[name] = float(own_ms) if own_ms is not None else wall_ms
        return FrameResult(stamp_ns, observations, detect_ms, update_ms, reports)
