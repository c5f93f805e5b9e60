"""Settings of a simulated run (frozen, validated on construction) and what a run reports."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum, IntEnum
from pathlib import Path
from typing import Any

import numpy as np

from tools.bags.msgdefs import BagFormat
from tools.errors import ToolError
from tools.sim.alvar import AlvarMode, AlvarNoise, FlipSource
from tools.sim.motion import WaveSettings
from tools.sim.overhead import OverheadSettings
from tools.sim.sensors import DroneNoise, GpsNoise, ImuTurnOn

__all__ = [
    "THESIS_TABLE3_K1",
    "TOPICS",
    "AlvarMode",
    "BagFormat",
    "FlipSource",
    "Scenario",
    "SimConfig",
    "SimSummary",
    "Subsystem",
    "subsystem_rngs",
]

THESIS_TABLE3_K1 = (2.5, 5.0, 10.0, 20.0, 100.0)
"""The K1 gains of the thesis's Table 3 straight-line runs (with K2 = 2, K3 = 0.1)."""

# 2021-12-09 00:00:00 UTC: the thesis's test season, so stamps look like the rig's.
DEFAULT_START_STAMP_NS = 1_639_008_000_000_000_000


class Scenario(Enum):
    """What the boat does in a run."""

    DOCKING = "docking"
    """APF path from a seeded random start to the dock, path-following controller."""
    STRAIGHT = "straight"
    """A straight path across the pool (the thesis's Table 3 runs), path-following."""
    CIRCLE = "circle"
    """Open-loop constant thrust and torque (the thesis's circular step input, Fig. 16)."""


class Subsystem(IntEnum):
    """Fixed slots of the run's SeedSequence: each subsystem's noise is independent and
    adding a consumer never changes another's numbers."""

    START = 0
    CURRENT = 1
    MOTOR = 2
    THRUST_NOISE = 3
    WAVES = 4
    IMU = 5
    GPS = 6
    DRONE = 7
    ALVAR = 8
    FLIP_REGIONS = 9
    RENDER = 10
    OVERHEAD = 11
    OVERHEAD_NOISE = 12


def subsystem_rngs(seed: int) -> dict[Subsystem, np.random.Generator]:
    """Return one generator per subsystem, all split from `SeedSequence(seed)`."""
    children = np.random.SeedSequence(seed).spawn(len(Subsystem))
    return {sub: np.random.default_rng(children[int(sub)]) for sub in Subsystem}


TOPICS: dict[str, str] = {
    "image": "/csi_cam_0/image_raw/compressed",
    "camera_info": "/csi_cam_0/camera_info",
    "imu": "/mavros/imu/data_raw",
    "gps": "/mavros/global_position/raw/fix",
    "truth": "/groundtruth/pose",
    "tf_static": "/tf_static",
    "alvar": "/ar_pose_marker",
}
"""The rig's Melodic-era topic names."""


@dataclass(frozen=True)
class SimConfig:
    """Everything that defines a simulated run (the same config and seed give the same bag).

    Attributes:
        scenario: what the boat does.
        seed: the run's seed; every random draw derives from it.
        duration_s: run length, s.
        fps: camera frame rate, Hz.
        resolution: (width, height) of the camera images, px.
        alvar: also write ar_track_alvar's /ar_pose_marker with flips (and flips.csv).
        alvar_mode: single tags flip on their own (independent, the embedded dataset's), or
            the whole camera pose jumps with every tag consistent with it (bundle).
        alvar_flips: what makes the wrong reports: the mirrored IPPE branch in drawn
            regions (mirror, the embedded dataset's), or iterative PnP on noisy corners
            (pnp, `tools.sim.alvar_pnp`).
        images: render and write camera images (False: everything else only).
        bag_format: ROS1 .bag or ROS2 .mcap.
        overhead: also write the overhead drone video (overhead.mp4, overhead.csv).
        gains: (K1, K2, K3) of the path-following controller; None: the scenario default.
        start_xy_heading: start pose (x m, y m, heading rad); None: the scenario default
            (docking: seeded random).
        dataset_dir: folder holding world.yaml, camera.yaml and boat.yaml.
        jpeg_quality: JPEG quality of the images, 1-100.
        workers: processes rendering frames (1: in this process). On this 2-core box the
            renderer already runs two threads, and 2 processes measured slower (1280x720:
            3.5 vs 2.9 frames/s), so 1 is the default; pixels are identical either way.
        controller_rate_hz: controller update rate, Hz; None: every 5 ms step (the thesis's
            gains oscillate out of the pool when held for 0.2 s, the rig's 5 Hz).
        current_max_mps: bound on the seeded water current / wind drift, m/s.
        motor_mismatch_std: extra seeded spread of the right motor's gain (fraction).
        imu_rate_hz, gps_rate_hz, truth_rate_hz, alvar_rate_hz: sensor rates, Hz.
        start_stamp_ns: stamp of t = 0, ns.
        progress: show a tqdm bar on stderr.
    """

    scenario: Scenario = Scenario.DOCKING
    seed: int = 0
    duration_s: float = 40.0
    fps: float = 15.0
    resolution: tuple[int, int] = (1280, 720)
    alvar: bool = False
    alvar_mode: AlvarMode = AlvarMode.INDEPENDENT
    alvar_flips: FlipSource = FlipSource.MIRROR
    images: bool = True
    bag_format: BagFormat = BagFormat.ROS1
    overhead: bool = False
    gains: tuple[float, float, float] | None = None
    start_xy_heading: tuple[float, float, float] | None = None
    dataset_dir: Path | None = None
    jpeg_quality: int = 80
    workers: int = 1
    controller_rate_hz: float | None = None
    current_max_mps: float = 0.03
    motor_mismatch_std: float = 0.03
    imu_rate_hz: float = 200.0
    gps_rate_hz: float = 5.0
    truth_rate_hz: float = 30.0
    alvar_rate_hz: float = 5.0
    start_stamp_ns: int = DEFAULT_START_STAMP_NS
    progress: bool = True
    waves: WaveSettings = field(default_factory=WaveSettings)
    imu_turn_on: ImuTurnOn = field(default_factory=ImuTurnOn)
    gps_noise: GpsNoise = field(default_factory=GpsNoise)
    drone_noise: DroneNoise = field(default_factory=DroneNoise)
    alvar_noise: AlvarNoise = field(default_factory=AlvarNoise)
    overhead_settings: OverheadSettings = field(default_factory=OverheadSettings)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and 0.5 <= self.duration_s <= 3600.0):
            raise ToolError(f"duration must be in [0.5, 3600] s, got {self.duration_s}")
        if not (0.5 <= self.fps <= 120.0):
            raise ToolError(f"fps must be in [0.5, 120], got {self.fps}")
        width, height = self.resolution
        if not (16 <= width <= 8192 and 16 <= height <= 8192):
            raise ToolError(f"resolution {width}x{height} is out of range")
        if not 1 <= self.jpeg_quality <= 100:
            raise ToolError(f"JPEG quality must be in 1..100, got {self.jpeg_quality}")
        if not isinstance(self.alvar_mode, AlvarMode):
            raise ToolError(f"alvar_mode must be an AlvarMode, got {self.alvar_mode!r}")
        if self.alvar_mode is not AlvarMode.INDEPENDENT and not self.alvar:
            raise ToolError(f"alvar mode {self.alvar_mode.value} needs the alvar stream on")
        if not isinstance(self.alvar_flips, FlipSource):
            raise ToolError(f"alvar_flips must be a FlipSource, got {self.alvar_flips!r}")
        if self.alvar_flips is not FlipSource.MIRROR and not self.alvar:
            raise ToolError(f"alvar flips {self.alvar_flips.value} need the alvar stream on")
        if self.workers < 1:
            raise ToolError(f"workers must be >= 1, got {self.workers}")
        if self.gains is not None and (len(self.gains) != 3
                                       or not all(math.isfinite(g) for g in self.gains)):
            raise ToolError(f"gains must be three finite numbers K1,K2,K3, got {self.gains}")
        if self.bag_format not in (BagFormat.ROS1, BagFormat.MCAP):
            raise ToolError(f"bag format must be ros1 or mcap, got {self.bag_format.value}")
        if self.controller_rate_hz is not None and not self.controller_rate_hz > 0:
            raise ToolError("controller_rate_hz must be > 0 (or None)")
        for name in ("imu_rate_hz", "gps_rate_hz", "truth_rate_hz", "alvar_rate_hz"):
            if not getattr(self, name) > 0:
                raise ToolError(f"{name} must be > 0")

    @property
    def bag_name(self) -> str:
        """run.bag or run.mcap."""
        return "run.bag" if self.bag_format is BagFormat.ROS1 else "run.mcap"

    def to_dict(self) -> dict[str, Any]:
        """Return the settings that define the run, JSON-ready (for sim.json)."""
        data: dict[str, Any] = {
            "scenario": self.scenario.value, "seed": self.seed, "duration_s": self.duration_s,
            "fps": self.fps, "resolution": list(self.resolution), "alvar": self.alvar,
            "alvar_mode": self.alvar_mode.value,
            "images": self.images, "format": self.bag_format.value, "overhead": self.overhead,
            "gains": list(self.gains) if self.gains else None,
            "start": list(self.start_xy_heading) if self.start_xy_heading else None,
            "jpeg_quality": self.jpeg_quality, "controller_rate_hz": self.controller_rate_hz,
            "current_max_mps": self.current_max_mps, "start_stamp_ns": self.start_stamp_ns,
        }
        # Only when not the default, so runs made before the PnP source read the same.
        if self.alvar_flips is not FlipSource.MIRROR:
            data["alvar_flips"] = self.alvar_flips.value
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SimConfig:
        """Rebuild a config from `to_dict` output (sim.json's "config"), to regenerate a run.

        Raises:
            ToolError: if a field is missing or invalid.
        """
        try:
            return cls(
                scenario=Scenario(data["scenario"]), seed=int(data["seed"]),
                duration_s=float(data["duration_s"]), fps=float(data["fps"]),
                resolution=(int(data["resolution"][0]), int(data["resolution"][1])),
                alvar=bool(data["alvar"]),
                # Runs recorded before bundle mode existed had independent flips.
                alvar_mode=AlvarMode(data.get("alvar_mode", AlvarMode.INDEPENDENT.value)),
                alvar_flips=FlipSource(data.get("alvar_flips", FlipSource.MIRROR.value)),
                images=bool(data["images"]),
                bag_format=BagFormat(data["format"]), overhead=bool(data["overhead"]),
                gains=tuple(data["gains"]) if data.get("gains") else None,
                start_xy_heading=tuple(data["start"]) if data.get("start") else None,
                jpeg_quality=int(data["jpeg_quality"]),
                controller_rate_hz=(None if data.get("controller_rate_hz") is None
                                    else float(data["controller_rate_hz"])),
                current_max_mps=float(data["current_max_mps"]),
                start_stamp_ns=int(data["start_stamp_ns"]))
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ToolError(f"not a sim config: {exc}") from exc


@dataclass(frozen=True)
class SimSummary:
    """What a run produced (also written as DIR/sim.json).

    Attributes:
        out_dir: the output folder.
        bag_path: the bag.
        files: every file written, by role.
        start_xy_heading: the start pose used (x m, y m, heading rad).
        gains: the controller gains used (empty for open-loop runs).
        current_mps: the water current drawn, map (x, y), m/s.
        docked: whether the boat met the docked condition.
        docked_at_s: when it first did, s (NaN if never).
        cross_track_rmse_m: path-following error of the run, m.
        max_yaw_rate_radps: max |r| over the run (Table 3's column), rad/s.
        counts: messages per topic.
        flips: mirrored alvar poses reported.
        bag_bytes: size of the bag, bytes.
        wall_s: time per stage (simulate, sensors, render, overhead, write), s.
        render_fps: frames rendered per wall second (NaN without images).
    """

    out_dir: Path
    bag_path: Path
    files: dict[str, Path]
    start_xy_heading: tuple[float, float, float]
    gains: tuple[float, ...]
    current_mps: tuple[float, float]
    docked: bool
    docked_at_s: float
    cross_track_rmse_m: float
    max_yaw_rate_radps: float
    counts: dict[str, int]
    flips: int
    bag_bytes: int
    wall_s: dict[str, float]
    render_fps: float

    def to_dict(self) -> dict[str, Any]:
        """Return the summary as JSON-ready values."""
        def clean(value: float) -> float | None:
            return None if not math.isfinite(value) else round(value, 6)

        return {
            "out_dir": str(self.out_dir), "bag": self.bag_path.name,
            # Names relative to out_dir, so a committed run's sim.json is machine-free.
            "files": {k: v.name for k, v in self.files.items()},
            "start": [round(v, 6) for v in self.start_xy_heading],
            "gains": list(self.gains), "current_mps": [round(v, 6) for v in self.current_mps],
            "docked": self.docked, "docked_at_s": clean(self.docked_at_s),
            "cross_track_rmse_m": clean(self.cross_track_rmse_m),
            "max_yaw_rate_radps": clean(self.max_yaw_rate_radps),
            "counts": dict(self.counts), "flips": self.flips, "bag_bytes": self.bag_bytes,
            "wall_s": {k: round(v, 3) for k, v in self.wall_s.items()},
            "render_fps": clean(self.render_fps),
        }
