"""The live runner's watchdog: which inputs have failed, and the neutral sequence.

Faults are detected from events, not long timeouts. A stream with a known period is
missing once its next sample is overdue on two clocks at once: the companion's wall clock
(less a short reordering grace) and the clock of another stream from the same world (the
camera is judged against the IMU's stamps; the IMU against the autopilot time carried by
the vehicle's other messages, e.g. SERVO_OUTPUT_RAW). A loaded computer that stalls the
simulator (or the autopilot's link) stalls every stream together, which moves neither
evidence clock and so trips nothing; a stalled camera or IMU, with the rest flowing, trips
one period plus a small margin after its last sample. The estimate is unhealthy after
`tagless_frames` processed frames in a row without an accepted tag (counted in frames, so
a stall does not count), or when the estimator says it is lost. Only the link, which has
no second clock, is judged on the wall clock alone.

When any input fails, thrust goes to neutral at once: explicit neutral RC overrides for
`neutral_hold_s` (so the autopilot sees zero thrust, not the last command held for
RC_OVERRIDE_TIME), then the overrides are released (back to the person's transmitter or
trim). Commands resume only after every input has been healthy for `recover_s`.

For each sample the watchdog keeps how overdue the stream was judged before it came
(the most that min(evidence, wall - grace) passed the expected stamp, ms; a trip needs
more than the margin), so a run reports the jitter its margins were set against
(`jitter_ms`).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Input", "StreamClock", "Watchdog", "WatchdogLimits"]


class Input(enum.Enum):
    """What the watchdog watches."""

    CAMERA = "camera"
    IMU = "imu"
    LINK = "link"
    ESTIMATE = "estimate"
    GEOFENCE = "geofence"


@dataclass(frozen=True)
class WatchdogLimits:
    """Detection margins (set from the arrival jitter `berth live --json` reports).

    Attributes:
        camera_margin_s: how late past one frame period a frame may be, s.
        imu_margin_s: how late past one sample period an IMU sample may be, s.
        grace_s: wall-clock allowance for the camera and MAVLink sockets delivering out
            of order (a frame read just after the IMU sample stamped after it), s.
        link_s: longest silence from the vehicle, wall clock, s (no evidence clock: the
            companion cannot reach a vehicle it cannot hear, so this bounds only a
            one-way loss; a two-way loss is the autopilot's RC_OVERRIDE_TIME).
        tagless_frames: processed frames in a row without an accepted tag that make
            the estimate unhealthy.
        neutral_hold_s: how long explicit neutral overrides are sent before release.
        recover_s: how long all inputs must be healthy before commands resume.
    """

    camera_margin_s: float = 0.04
    imu_margin_s: float = 0.04
    grace_s: float = 0.015
    link_s: float = 0.5
    tagless_frames: int = 2
    neutral_hold_s: float = 0.3
    recover_s: float = 0.5

    def scaled(self, factor: float) -> WatchdogLimits:
        """Return the margins and the link limit times `factor` (a loaded machine)."""
        return WatchdogLimits(self.camera_margin_s * factor, self.imu_margin_s * factor,
                              self.grace_s * factor, self.link_s * factor,
                              self.tagless_frames, self.neutral_hold_s, self.recover_s)


@dataclass
class StreamClock:
    """A periodic stream: its last stamp, its period and how late its samples came.

    Attributes:
        default_period_ns: period assumed until 8 intervals are seen, ns.
        last_stamp_ns: stamp of the newest sample on its own clock (the autopilot's for
            the IMU, so its evidence needs no clock mapping), ns.
        last_local_ns: the same stamp on the companion clock, ns.
        intervals_ns: recent stamp intervals, ns.
        lateness_ns: per sample, the most it was judged overdue before it came, ns.
        worst_ns: the most the current expected sample has been judged overdue, ns.
    """

    default_period_ns: int
    last_stamp_ns: int | None = None
    last_local_ns: int | None = None
    intervals_ns: deque[int] = field(default_factory=lambda: deque(maxlen=32))
    lateness_ns: deque[int] = field(default_factory=lambda: deque(maxlen=4096))
    worst_ns: int | None = None

    @property
    def period_ns(self) -> int:
        """The median recent interval (the default until enough are seen), ns."""
        if len(self.intervals_ns) < 8:
            return self.default_period_ns
        return int(np.median(list(self.intervals_ns)))  # one atomic copy: two threads read it

    def expected_ns(self) -> int | None:
        """Stamp the next sample should carry, ns (None before the first)."""
        return None if self.last_stamp_ns is None else self.last_stamp_ns + self.period_ns

    def sample(self, stamp_ns: int, local_ns: int | None = None) -> None:
        """Record a sample (own clock, companion clock), and how overdue it was judged."""
        if self.worst_ns is not None:
            self.lateness_ns.append(self.worst_ns)
        self.worst_ns = None
        if self.last_stamp_ns is not None and stamp_ns > self.last_stamp_ns:
            self.intervals_ns.append(stamp_ns - self.last_stamp_ns)
        if self.last_stamp_ns is None or stamp_ns > self.last_stamp_ns:
            self.last_stamp_ns = stamp_ns
            self.last_local_ns = stamp_ns if local_ns is None else local_ns

    def overdue(self, evidence_ns: int | None, wall_ns: int, margin_ns: int) -> bool:
        """True when both clocks have passed the expected stamp by more than the margin.

        Args:
            evidence_ns: the other stream's newest time, on this stream's own clock.
            wall_ns: the companion clock now (less the reordering grace).
            margin_ns: how late a sample may be.
        """
        expected = self.expected_ns()
        if expected is None or self.last_local_ns is None:
            return True  # never seen counts as failed
        if evidence_ns is None:
            return False  # nothing to judge by: the link limit covers total silence
        period = self.period_ns
        overdue = min(evidence_ns - expected, wall_ns - (self.last_local_ns + period))
        self.worst_ns = overdue if self.worst_ns is None else max(self.worst_ns, overdue)
        return overdue > margin_ns


def _stats_ms(values_ns: deque[int]) -> dict[str, float]:
    if not values_ns:
        return {"median": math.nan, "p99": math.nan, "max": math.nan, "n": 0}
    arr = np.asarray(values_ns, dtype=float) * 1e-6
    return {"median": float(np.median(arr)), "p99": float(np.percentile(arr, 99)),
            "max": float(np.max(arr)), "n": int(arr.size)}


@dataclass
class Watchdog:
    """Decide from input events whether berth may command thrust.

    Stamps are ns on the companion's monotonic clock, except the IMU's and the vehicle's
    own times, which the IMU is judged on in the autopilot's clock (no mapping error);
    the IMU's companion stamps (through the TIMESYNC clock map) judge the camera.
    """

    limits: WatchdogLimits = field(default_factory=WatchdogLimits)
    camera: StreamClock = field(default_factory=lambda: StreamClock(66_666_667))
    imu: StreamClock = field(default_factory=lambda: StreamClock(20_000_000))
    vehicle_time_ns: int | None = None
    link_ns: int | None = None
    link_gaps_ns: deque[int] = field(default_factory=lambda: deque(maxlen=4096))
    tagless_run: int = 0
    ever_accepted: bool = False
    estimate_lost: bool = False
    fenced: bool = False
    tripped_at_ns: int | None = None
    healthy_since_ns: int | None = None
    trips: list[tuple[int, tuple[str, ...]]] = field(default_factory=list)
    trip_details: list[dict[str, float | None]] = field(default_factory=list)

    # -- events ------------------------------------------------------------------------
    def on_frame(self, stamp_ns: int) -> None:
        """A camera frame arrived (stamped on the companion clock)."""
        self.camera.sample(stamp_ns)

    def on_imu(self, autopilot_ns: int, companion_ns: int) -> None:
        """An IMU sample arrived (its autopilot stamp, and that on the companion clock)."""
        self.imu.sample(autopilot_ns, companion_ns)

    def on_vehicle_time(self, stamp_ns: int) -> None:
        """A streamed non-IMU message carried the autopilot's time (its own clock, ns)."""
        if self.vehicle_time_ns is None or stamp_ns > self.vehicle_time_ns:
            self.vehicle_time_ns = stamp_ns

    def on_link(self, arrival_ns: int) -> None:
        """Any message from the vehicle arrived."""
        if self.link_ns is not None:
            self.link_gaps_ns.append(arrival_ns - self.link_ns)
        self.link_ns = arrival_ns

    def on_estimate(self, accepted_tags: int, lost: bool) -> None:
        """A processed frame accepted this many tags; the estimator says lost or not."""
        self.tagless_run = 0 if accepted_tags > 0 else self.tagless_run + 1
        self.ever_accepted = self.ever_accepted or accepted_tags > 0
        self.estimate_lost = lost

    # -- decisions ---------------------------------------------------------------------
    def failing(self, now_ns: int) -> tuple[Input, ...]:
        """Return the inputs that have failed (never seen counts as failed) or fenced."""
        grace = int(self.limits.grace_s * 1e9)
        wall = now_ns - grace
        out = []
        if self.camera.overdue(self.imu.last_local_ns, wall,
                               int(self.limits.camera_margin_s * 1e9)):
            out.append(Input.CAMERA)
        if self.imu.overdue(self.vehicle_time_ns, wall, int(self.limits.imu_margin_s * 1e9)):
            out.append(Input.IMU)
        if self.link_ns is None or now_ns - self.link_ns > self.limits.link_s * 1e9:
            out.append(Input.LINK)
        if (not self.ever_accepted or self.estimate_lost
                or self.tagless_run >= self.limits.tagless_frames):
            out.append(Input.ESTIMATE)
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
                self.trip_details.append(self._details(now_ns))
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

    def _details(self, now_ns: int) -> dict[str, float | None]:
        """Return, at a trip, how far each clock was past each stream's last stamp, ms."""
        def since(stamp: int | None, reference: int | None) -> float | None:
            return None if stamp is None or reference is None else (reference - stamp) * 1e-6

        return {"camera_by_wall_ms": since(self.camera.last_stamp_ns, now_ns),
                "camera_by_imu_ms": since(self.camera.last_stamp_ns, self.imu.last_local_ns),
                "imu_by_wall_ms": since(self.imu.last_local_ns, now_ns),
                "imu_by_vehicle_ms": since(self.imu.last_stamp_ns, self.vehicle_time_ns),
                "link_by_wall_ms": since(self.link_ns, now_ns),
                "tagless_frames": float(self.tagless_run)}

    def neutral_phase(self, now_ns: int) -> str:
        """Return 'neutral' (send neutral overrides), 'release' or 'idle' while tripped."""
        if self.tripped_at_ns is None:
            return "idle"
        held_s = (now_ns - self.tripped_at_ns) * 1e-9
        return "neutral" if held_s < self.limits.neutral_hold_s else "release"

    def jitter_ms(self) -> dict[str, dict[str, float]]:
        """Return how overdue camera and IMU samples were judged, and the link's gaps, ms."""
        return {"camera_lateness": _stats_ms(self.camera.lateness_ns),
                "imu_lateness": _stats_ms(self.imu.lateness_ns),
                "camera_period": {"ms": self.camera.period_ns * 1e-6},
                "imu_period": {"ms": self.imu.period_ns * 1e-6},
                "link_gap": _stats_ms(self.link_gaps_ns)}
