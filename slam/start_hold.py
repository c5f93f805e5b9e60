"""Holding off the first keyframe while an ar_track_alvar bundle jump may be in progress.

A bundle jump reports every tag from one wrong camera (the mirrored branch of one tag),
so a frame inside it is perfectly self-consistent: a start there initialises on the
jump, and its tags, the corners and the IMU then fight for seconds (the IMU bias learned
meanwhile is wrong too). What a jump does not do is turn with the boat: the mirrored
branch's angle changes with the viewpoint (2-12 deg/s on an approach), while the
gyro measures the true turn to a fraction of a degree. So a bundled pose-only start is
held: each frame's own PnP rotation, carried back by the gyro's integrated rotation to
the hold's first stamp, must agree with the other held frames', and the estimator is
initialised at the window's first frame once `hold_s` of frames agreed. A frame off the
window's mean by a switch restarts the window at itself (a jump that ends is a switch the
gyro did not see either: whichever side the hold started on, it restarts on the side that
follows); a window whose later half drifted from its earlier half (a branch turning
against the gyro) drops the earlier half and waits on. The held frames and IMU samples
are then replayed into the estimator, so they get estimates too, late by the hold; the
frames given up are reported with all their tags rejected. A jump whose branch angle
holds still for `hold_s` still passes (the bundle-jump tracking then handles it).

A one-tag frame's PnP cannot be trusted for this (its own branch is the ambiguity), so
it neither confirms nor breaks a hold; a start that never settles is committed after
`max_s` (`bundle_jump_max_s`) anyway.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from slam.config import EstimatorConfig
from slam.factors import pnp_base_pose
from slam.frame_tags import is_bundle_frame
from slam.health import RejectReason, UpdateReport
from tags.types import FloatArray, ImuSample, TagObservation

__all__ = ["HeldEvent", "StartHold", "held_report", "rotation_offsets_rad", "start_rotation"]

# The frames' rotations, carried back to the hold's first stamp by the gyro, must agree:
# a switch (a jump's start or end) moves one frame's by more than _STEP_RAD from the
# window's mean; a jump's turning branch moves the window's later half's mean by more
# than _DRIFT_RAD from its earlier half's. Bundle reports carry about 1 deg of rotation
# noise per axis (a mean of 5 frames: 0.45 deg, a difference of two: 0.65 deg); the gyro's
# bias turns by < 0.2 deg/s; a jump's branch angle turns by 2-12 deg/s and switches by
# 10-40 deg (development seeds 3-38 of tools.sim's bundle source).
_STEP_RAD = float(np.radians(6.0))
_DRIFT_RAD = float(np.radians(2.5))

HeldEvent = tuple[int, ImuSample | None, list[TagObservation] | None]
"""(stamp_ns, an IMU sample or None, a frame's tags or None), in arrival order."""


def start_rotation(R_map_base: FloatArray, R_base_delta: FloatArray) -> FloatArray:
    """Return the rotation a frame implies at the hold's start, via the gyro, 3x3.

    Args:
        R_map_base: the frame's rotation (its PnP), 3x3.
        R_base_delta: the gyro's integrated rotation from the hold's start to the frame,
            in base_link, 3x3.
    """
    # R_start = R_now dR^T
    return np.asarray(R_map_base @ R_base_delta.T)


def rotation_offsets_rad(R_reference: FloatArray, rotations: list[FloatArray]) -> FloatArray:
    """Return each rotation's tangent offset from a reference, (N, 3) rad."""
    reference = gtsam.Rot3(R_reference)
    return np.array([gtsam.Rot3.Logmap(reference.between(gtsam.Rot3(R))) for R in rotations]
                    ).reshape(-1, 3)


@dataclass
class _Frame:
    """A held frame: its stamp and the start rotation it implies."""

    stamp_ns: int
    R_start: FloatArray


class StartHold:
    """Hold a bundled pose-only start until the gyro confirms its frames (see above).

    Args:
        config: `start_hold_s`, `bundle_jump_max_s`, the rig's T_base_imu and the layout.
    """

    def __init__(self, config: EstimatorConfig) -> None:
        assert config.start_hold_s is not None
        self._config = config
        self._hold_s = config.start_hold_s
        self._max_s = max(config.bundle_jump_max_s or 0.0, config.start_hold_s)
        self._R_base_imu = np.asarray(config.rig.T_base_imu.rotation().matrix())
        self._started_ns: int | None = None
        self._R_base_delta = np.eye(3)
        self._gyro_ns: int | None = None
        self._frames: list[_Frame] = []
        self._events: list[HeldEvent] = []

    @classmethod
    def for_config(cls, config: EstimatorConfig) -> StartHold | None:
        """Return a hold for an estimator with this config, None if it holds no start."""
        if config.start_hold_s is None or not config.use_imu \
                or config.bundle_jump_max_s is None:
            return None
        return cls(config)

    @property
    def holding(self) -> bool:
        """Return True while frames are held."""
        return self._started_ns is not None

    def wants(self, observations: list[TagObservation]) -> bool:
        """Return True if a frame before initialisation goes to the hold.

        A hold starts at a bundle frame of pose-only tags and then takes every frame.
        """
        return self.holding or is_bundle_frame(observations, self._config)

    def add_imu(self, sample: ImuSample) -> None:
        """Integrate a held IMU sample into the gyro's rotation since the start, keep it."""
        if not self.holding:
            return
        if self._gyro_ns is not None and sample.stamp_ns > self._gyro_ns:
            dt_s = (sample.stamp_ns - self._gyro_ns) * 1e-9
            # R_base(t + dt) = R_base(t) R_base_imu Exp(w dt) R_base_imu^T
            step = np.asarray(gtsam.Rot3.Expmap(
                np.asarray(sample.gyro_radps, dtype=float) * dt_s).matrix())
            self._R_base_delta = self._R_base_delta @ self._R_base_imu @ step \
                @ self._R_base_imu.T
        self._gyro_ns = sample.stamp_ns
        self._events.append((sample.stamp_ns, sample, None))

    def add_frame(self, stamp_ns: int, observations: list[TagObservation]
                  ) -> tuple[list[UpdateReport], list[HeldEvent] | None]:
        """Hold a frame; return the events to replay once the start is settled.

        Args:
            stamp_ns: the frame's stamp, ns.
            observations: its tags.

        Returns:
            The reports of the frames given up for good (every tag of theirs counts as
            rejected), and None while holding, otherwise the settled window's events
            from its first frame on (the estimator initialises at the first and
            replays the rest).
        """
        if self._started_ns is None:
            self._started_ns = stamp_ns
        self._events.append((stamp_ns, None, observations))
        known = sum(o.tag_id in self._config.layout for o in observations)
        solved = pnp_base_pose(observations, self._config) if known >= 2 else None
        dropped: list[UpdateReport] = []
        if solved is not None:
            frame = _Frame(stamp_ns, start_rotation(np.asarray(solved[0].rotation().matrix()),
                                                    self._R_base_delta))
            if self._frames and float(np.linalg.norm(rotation_offsets_rad(
                    self._frames[0].R_start, [f.R_start for f in self._frames]
                    ).mean(axis=0) - rotation_offsets_rad(self._frames[0].R_start,
                                                          [frame.R_start])[0])) > _STEP_RAD:
                # A switch the gyro did not turn: restart on the side that follows.
                dropped = self._drop_before(stamp_ns)
            self._frames.append(frame)
        if not self._frames:
            return dropped, self.release()
        span_s = (stamp_ns - self._frames[0].stamp_ns) * 1e-9
        if (stamp_ns - self._started_ns) * 1e-9 >= self._max_s:
            return dropped, self.release()
        if span_s < self._hold_s:
            return dropped, None
        offsets = rotation_offsets_rad(self._frames[0].R_start,
                                       [f.R_start for f in self._frames])
        half = len(offsets) // 2
        if float(np.linalg.norm(offsets[half:].mean(axis=0) - offsets[:half].mean(axis=0))) \
                > _DRIFT_RAD:
            # The frames turn against the gyro: a jump's branch; wait on the later half.
            return dropped + self._drop_before(self._frames[half].stamp_ns), None
        return dropped, self.release()

    def _drop_before(self, stamp_ns: int) -> list[UpdateReport]:
        """Give up the held frames and samples before a stamp; return the frames' reports."""
        reports = [held_report(s, o, dropped=True) for s, _, o in self._events
                   if o is not None and s < stamp_ns]
        self._events = [e for e in self._events if e[0] >= stamp_ns]
        self._frames = [f for f in self._frames if f.stamp_ns >= stamp_ns]
        return reports

    def release(self) -> list[HeldEvent]:
        """Stop holding; return the held events from the window's first frame on."""
        first_ns = self._frames[0].stamp_ns if self._frames else None
        events = [e for e in self._events if first_ns is None or e[0] >= first_ns]
        self._started_ns, self._frames, self._events = None, [], []
        return events


def held_report(stamp_ns: int, observations: list[TagObservation],
                dropped: bool = False) -> UpdateReport:
    """Return the report of a held frame (dropped: given up, its tags rejected)."""
    return UpdateReport(stamp_ns, 0.0, 0, ((RejectReason.NOT_INITIALISED, len(observations)),),
                        lost=True, rejected_tag_ids=tuple(o.tag_id for o in observations)
                        if dropped else ())
