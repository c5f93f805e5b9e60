"""What `berth live` runs: its modes and its configuration record."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from pathlib import Path

from tools.live.recorder import RecorderLimits
from tools.live.watchdog import WatchdogLimits

__all__ = ["LiveConfig", "LiveMode", "ThrustMode"]


class LiveMode(enum.Enum):
    """What the runner does with its estimate."""

    ESTIMATE_ONLY = "estimate-only"  # no commands at all (the first pool day)
    HOLD = "hold"  # neutral thrust under berth's watch (no station keeping yet)
    DOCK = "dock"  # plan from where the boat is and dock


class ThrustMode(enum.Enum):
    """How thrust reaches the motors (see tools/live/outputs.py for the trade-offs)."""

    RC = "rc"
    GUIDED = "guided"


@dataclass(frozen=True)
class LiveConfig:
    """What `berth live` runs (files default to datasets/pool)."""

    connect: str
    source: str
    mode: LiveMode = LiveMode.ESTIMATE_ONLY
    thrust: ThrustMode = ThrustMode.RC
    max_duration_s: float = 60.0
    out_dir: Path | None = None
    world: Path | None = None
    camera: Path | None = None
    boat: Path | None = None
    controller: str = "dock"
    planner: str = "wavefront"
    imu_message: str = "HIGHRES_IMU"
    imu_rate_hz: float = 50.0
    command_rate_hz: float = 20.0
    odometry_rate_hz: float = 20.0
    frame_wait_s: float = 0.15
    timeline_s: float = 60.0
    signing_key: Path | None = None
    allow_unsigned: bool = False
    set_mode: bool = True
    stop_when_docked_s: float | None = 1.0
    watchdog: WatchdogLimits = field(default_factory=WatchdogLimits)
    recorder: RecorderLimits = field(default_factory=RecorderLimits)
