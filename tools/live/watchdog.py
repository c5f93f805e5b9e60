"""The live runner's watchdog: which inputs are stale or unhealthy, and the neutral sequence.

When any input fails, thrust goes to neutral at once: explicit neutral RC overrides for
`neutral_hold_s` (so the autopilot sees zero thrust, not the last command held for
RC_OVERRIDE_TIME), then the overrides are released (back to the person's transmitter or
trim). Commands resume only after every input has been healthy for `recover_s`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

__all__ = ["Input", "Watchdog", "WatchdogLimits"]


class Input(enum.Enum):
    """What the watchdog watches."""

    CAMERA = "camera"
    IMU = "imu"
    LINK = "link"
    ESTIMATE = "estimate"
    GEOFENCE = "geofence"


@dataclass(frozen=True)
class WatchdogLimits:
    """Staleness limits, s (tuned to a 20 Hz camera and a 50 Hz IMU stream).

    Attributes:
        camera_s: longest gap between camera frames.
        imu_s: longest gap between IMU samples.
        link_s: longest gap between any two messages from the vehicle.
        estimate_s: longest time without an accepted tag (the estimate coasts on IMU).
        neutral_hold_s: how long explicit neutral overrides are sent before release.
        recover_s: how long all inputs must be healthy before commands resume.
    """

    camera_s: float = 0.15
    imu_s: float = 0.10
    link_s: float = 0.25
    estimate_s: float = 0.5
    neutral_hold_s: float = 0.3
    recover_s: float = 0.5

    def scaled(self, factor: float) -> WatchdogLimits:
        """Return the staleness limits times `factor` (a loaded development machine)."""
        return WatchdogLimits(self.camera_s * factor, self.imu_s * factor,
                              self.link_s * factor, self.estimate_s * factor,
                              self.neutral_hold_s, self.recover_s)


@dataclass
class Watchdog:
    """Track the inputs' last good times (companion ns) and decide whether to command."""

    limits: WatchdogLimits = field(default_factory=WatchdogLimits)
    last_ns: dict[Input, int] = field(default_factory=dict)
    fenced: bool = False
    tripped_at_ns: int | None = None
    healthy_since_ns: int | None = None
    trips: list[tuple[int, tuple[str, ...]]] = field(default_factory=list)

    def feed(self, what: Input, now_ns: int) -> None:
        """Record a good sample of an input."""
        self.last_ns[what] = now_ns

    def failing(self, now_ns: int) -> tuple[Input, ...]:
        """Return the inputs that are stale (never seen counts as stale) or fenced."""
        limit_s = {Input.CAMERA: self.limits.camera_s, Input.IMU: self.limits.imu_s,
                   Input.LINK: self.limits.link_s, Input.ESTIMATE: self.limits.estimate_s}
        out = [what for what, limit in limit_s.items()
               if now_ns - self.last_ns.get(what, -(10**18)) > limit * 1e9]
        if self.fenced:
            out.append(Input.GEOFENCE)
        return tuple(out)

    def update(self, now_ns: int) -> bool:
        """Advance the state machine; return True when commands may be sent."""
        failing = self.failing(now_ns)
        if failing:
            if self.tripped_at_ns is None:
                self.tripped_at_ns = now_ns
                self.trips.append((now_ns, tuple(f.value for f in failing)))
            self.healthy_since_ns = None
            return False
        if self.tripped_at_ns is None:
            return True
        if self.healthy_since_ns is None:
            self.healthy_since_ns = now_ns
        if now_ns - self.healthy_since_ns >= self.limits.recover_s * 1e9:
            self.tripped_at_ns = None
            self.healthy_since_ns = None
            return True
        return False

    def neutral_phase(self, now_ns: int) -> str:
        """Return 'neutral' (send neutral overrides), 'release' or 'idle' while tripped."""
        if self.tripped_at_ns is None:
            return "idle"
        held_s = (now_ns - self.tripped_at_ns) * 1e-9
        return "neutral" if held_s < self.limits.neutral_hold_s else "release"
