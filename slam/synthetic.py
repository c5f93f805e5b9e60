"""Synthetic runs with exact truth for tests and benchmarks: a smooth boat trajectory in
the pool, IMU from its derivatives plus noise, and tag observations from projecting the
layout's corners through the camera, with optional injected IPPE flips.

Flip styles:
    SWAP   both IPPE solutions kept, the wrong branch reported as best (corners honest).
    ALVAR  pose-only observations (ar_track_alvar): one solution per tag, during flip
           episodes the wrong branch for every visible tag, corners synthesized from it.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterator
from dataclasses import dataclass

import gtsam
import numpy as np

from tags.camera import CameraModel
from tags.layout import TagLayout
from tags.pose import observe_tag
from tags.rig import RigConfig
from tags.types import FloatArray, ImuSample, Pose3, TagObservation, TagPoseSolution, TruthPose

__all__ = ["FlipStyle", "SyntheticConfig", "SyntheticRun", "boat_pose_at", "make_run",
           "observe_frame"]

_G = 9.80665


class FlipStyle(enum.Enum):
    """How wrong IPPE branches are injected."""

    NONE = "none"
    SWAP = "swap"
    ALVAR = "alvar"


@dataclass(frozen=True)
class SyntheticConfig:
    """Settings of a synthetic run.

    Attributes:
        duration_s: run length, s.
        camera_hz, imu_hz: sensor rates, Hz.
        corner_noise_px: corner noise sigma, px.
        flips: flip style.
        flip_every_s, flip_length_s: flip episodes start every `flip_every_s` and last
            `flip_length_s`, s.
        imu_noise: add white noise and constant biases to the IMU.
        seed: random seed.
        min_tag_px: smallest tag side kept, px.
        max_viewing_angle_deg: tags seen more obliquely are not detected, deg.
        with_imu: generate IMU samples.
        base_height_m: base_link above the waterline (truth z offset), m.
        blind_s: (start, end) intervals with no tag observations, s.
        kidnap_at_s: from this time on the truth is shifted by `kidnap_offset_m` while
            the IMU feels nothing (a kidnapped boat); None for no kidnap.
        kidnap_offset_m: the shift in map, m.
    """

    duration_s: float = 30.0
    camera_hz: float = 15.0
    imu_hz: float = 200.0
    corner_noise_px: float = 0.5
    flips: FlipStyle = FlipStyle.NONE
    flip_every_s: float = 6.0
    flip_length_s: float = 2.0
    imu_noise: bool = True
    seed: int = 0
    min_tag_px: float = 12.0
    max_viewing_angle_deg: float = 75.0
    with_imu: bool = True
    base_height_m: float = 0.0
    blind_s: tuple[tuple[float, float], ...] = ()
    kidnap_at_s: float | None = None
    kidnap_offset_m: tuple[float, float, float] = (1.0, 0.0, 0.0)


def boat_pose_at(t_s: float) -> Pose3:
    """Return the truth T_map_base at time t: a slow figure in the pool facing the dock.

    x in [0.6, 1.6] m, y in [-1, 1] m, heading around pi (bow toward the dock) +- 35 deg,
    heave +-5 mm, roll and pitch +-1 deg.
    """
    w = 2.0 * math.pi / 40.0
    x = 1.1 + 0.5 * math.cos(w * t_s)
    y = 1.0 * math.sin(2.0 * w * t_s * 0.5) * math.cos(0.3 * w * t_s)
    z = 0.005 * math.sin(2.0 * math.pi * 0.5 * t_s)
    heading = math.pi + 0.6 * math.sin(w * 1.5 * t_s)
    roll = math.radians(1.0) * math.sin(2.0 * math.pi * 0.4 * t_s)
    pitch = math.radians(1.0) * math.sin(2.0 * math.pi * 0.3 * t_s + 1.0)
    return gtsam.Pose3(gtsam.Rot3.Ypr(heading, pitch, roll), np.array([x, y, z]))


def _imu_truth(t_s: float, T_base_imu: Pose3, h: float = 1e-3) -> tuple[FloatArray, FloatArray]:
    # Central differences of the IMU frame's pose: a = d2p/dt2, omega = Log(R^T R+)/h.
    def imu_pose(t: float) -> Pose3:
        return boat_pose_at(t).compose(T_base_imu)

    p_minus, p0, p_plus = (np.asarray(imu_pose(t_s + d).translation()) for d in (-h, 0.0, h))
    accel_map = (p_plus - 2.0 * p0 + p_minus) / h**2
    R0 = imu_pose(t_s).rotation()
    omega = (gtsam.Rot3.Logmap(imu_pose(t_s - h).rotation().between(
        imu_pose(t_s + h).rotation()))) / (2.0 * h)
    # specific force f = R^T (a - g_vec), g_vec = (0, 0, -g)
    specific = np.asarray(R0.matrix()).T @ (accel_map + np.array([0.0, 0.0, _G]))
    return specific, np.asarray(omega)


@dataclass(frozen=True)
class SyntheticRun:
    """A generated run: time-ordered events and truth at every camera frame.

    Attributes:
        imu: IMU samples.
        frames: (stamp_ns, observations) per camera frame.
        truth: truth pose per camera frame.
        flipped_stamps_ns: frames during a flip episode.
    """

    imu: tuple[ImuSample, ...]
    frames: tuple[tuple[int, tuple[TagObservation, ...]], ...]
    truth: tuple[TruthPose, ...]
    flipped_stamps_ns: frozenset[int]

    def events(self) -> Iterator[tuple[int, ImuSample | tuple[TagObservation, ...]]]:
        """Yield (stamp_ns, IMU sample or frame observations) in time order."""
        i = 0
        for stamp_ns, obs in self.frames:
            while i < len(self.imu) and self.imu[i].stamp_ns <= stamp_ns:
                yield self.imu[i].stamp_ns, self.imu[i]
                i += 1
            yield stamp_ns, obs
        while i < len(self.imu):
            yield self.imu[i].stamp_ns, self.imu[i]
            i += 1


def observe_frame(stamp_ns: int, T_map_base: Pose3, layout: TagLayout, camera: CameraModel,
                  rig: RigConfig, rng: np.random.Generator, noise_px: float,
                  min_tag_px: float = 12.0,
                  max_viewing_angle_deg: float = 75.0) -> list[TagObservation]:
    """Return the tags a camera at this pose would detect, with noisy corners.

    A tag is kept if all corners are in front, inside the image, it faces the camera
    within `max_viewing_angle_deg`, and its mean side is at least `min_tag_px`.
    """
    T_cam_map = T_map_base.compose(rig.T_base_cam).inverse()
    width, height = camera.size
    out = []
    for spec in layout:
        corners_cam = np.array([T_cam_map.transformFrom(p) for p in spec.corners_map()])
        if np.any(corners_cam[:, 2] < 0.05):
            continue
        centre = T_cam_map.transformFrom(spec.T_map_tag.translation())
        normal = T_cam_map.rotation().matrix() @ spec.T_map_tag.rotation().matrix()[:, 2]
        cos_view = float(-normal @ centre / np.linalg.norm(centre))
        if cos_view < math.cos(math.radians(max_viewing_angle_deg)):
            continue
        px = camera.project(corners_cam)
        if not np.all(np.isfinite(px)):
            continue
        if np.any(px < 1) or np.any(px[:, 0] > width - 2) or np.any(px[:, 1] > height - 2):
            continue
        side = float(np.mean(np.linalg.norm(px - np.roll(px, 1, axis=0), axis=1)))
        if side < min_tag_px:
            continue
        noisy = px + rng.normal(0.0, noise_px, px.shape)
        obs = observe_tag(stamp_ns, spec.tag_id, noisy, spec.size_m, camera)
        if obs is not None:
            out.append(obs)
    return out


def _flip(obs: TagObservation, style: FlipStyle, camera: CameraModel) -> TagObservation:
    from dataclasses import replace

    from tags.pose import project_tag_corners

    if len(obs.solutions) < 2:
        return obs
    wrong = obs.solutions[1]
    if style is FlipStyle.SWAP:
        return replace(obs, solutions=(wrong, obs.solutions[0]))
    return replace(obs, corners_px=project_tag_corners(camera, wrong.T_cam_tag, obs.size_m),
                   solutions=(TagPoseSolution(wrong.T_cam_tag, 0.0),), corners_measured=False)


def _alvar(obs: TagObservation, camera: CameraModel) -> TagObservation:
    # Pose-only: keep the best branch, corners re-synthesized from it.
    from dataclasses import replace

    from tags.pose import project_tag_corners

    best = obs.solutions[0]
    return replace(obs, corners_px=project_tag_corners(camera, best.T_cam_tag, obs.size_m),
                   solutions=(TagPoseSolution(best.T_cam_tag, 0.0),), corners_measured=False)


def make_run(layout: TagLayout, camera: CameraModel, rig: RigConfig,
             config: SyntheticConfig) -> SyntheticRun:
    """Generate a synthetic run (deterministic for a seed)."""
    rng = np.random.default_rng(config.seed)
    imu: list[ImuSample] = []
    if config.with_imu:
        noise = rig.imu
        accel_bias = rng.normal(0.0, 0.02, 3) if config.imu_noise else np.zeros(3)
        gyro_bias = rng.normal(0.0, 0.002, 3) if config.imu_noise else np.zeros(3)
        n_imu = int(config.duration_s * config.imu_hz) + 1
        sqrt_rate = math.sqrt(config.imu_hz)
        for i in range(n_imu):
            t_s = i / config.imu_hz
            specific, omega = _imu_truth(t_s, rig.T_base_imu)
            if config.imu_noise:
                specific = specific + accel_bias + rng.normal(
                    0.0, noise.accel_noise_density * sqrt_rate, 3)
                omega = omega + gyro_bias + rng.normal(
                    0.0, noise.gyro_noise_density * sqrt_rate, 3)
            imu.append(ImuSample(round(t_s * 1e9), specific, omega))
    frames = []
    truth = []
    flipped: set[int] = set()
    n_frames = int(config.duration_s * config.camera_hz)
    for i in range(n_frames):
        # Offset camera from IMU ticks so frames fall between samples.
        t_s = (i + 0.37) / config.camera_hz
        stamp_ns = round(t_s * 1e9)
        T_map_base = boat_pose_at(t_s)
        shift = np.array([0.0, 0.0, config.base_height_m])
        if config.kidnap_at_s is not None and t_s >= config.kidnap_at_s:
            shift = shift + np.asarray(config.kidnap_offset_m, dtype=float)
        T_map_base = gtsam.Pose3(T_map_base.rotation(), T_map_base.translation() + shift)
        truth.append(TruthPose(stamp_ns, T_map_base))
        obs = observe_frame(stamp_ns, T_map_base, layout, camera, rig, rng,
                            config.corner_noise_px, config.min_tag_px,
                            config.max_viewing_angle_deg)
        in_flip = (config.flips is not FlipStyle.NONE and t_s > 3.0
                   and (t_s % config.flip_every_s) < config.flip_length_s)
        if in_flip:
            flipped.add(stamp_ns)
            obs = [_flip(o, config.flips, camera) for o in obs]
        if config.flips is FlipStyle.ALVAR:
            obs = [o if not o.corners_measured else _alvar(o, camera) for o in obs]
        if any(start <= t_s < end for start, end in config.blind_s):
            obs = []
        frames.append((stamp_ns, tuple(obs)))
    return SyntheticRun(tuple(imu), tuple(frames), tuple(truth), frozenset(flipped))
