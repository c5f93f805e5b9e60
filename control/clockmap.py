"""The autopilot's boot clock on the companion's clock: offset and drift from TIMESYNC."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from control.errors import VehicleLinkError

__all__ = ["ClockMap"]


@dataclass
class ClockMap:
    """Map the autopilot's boot clock to the companion's clock (offset + drift).

    Each sample pairs a companion time (the midpoint of a TIMESYNC round trip, or the
    arrival of SYSTEM_TIME) with the autopilot time it carried; its error is at most
    half the round trip. The offset comes from the fastest round trip of the last
    `window_s` (a loaded computer delays many replies, never speeds one up), so it only
    moves when a better sample arrives and IMU stamps stay smooth; the drift is the slope
    through the fastest sample of each 10 s bin once the bins span 60 s.

    Attributes:
        window_s: how far back samples count, s.
        samples: (companion_ns, autopilot_ns, rtt_ns), newest last.
        round_trip_ns: TIMESYNC round trips seen, newest last.
    """

    window_s: float = 120.0
    samples: deque[tuple[int, int, int]] = field(default_factory=lambda: deque(maxlen=512))
    round_trip_ns: deque[int] = field(default_factory=lambda: deque(maxlen=256))
    _offset_ns: float | None = None
    _anchor_ns: int = 0
    _slope: float = 1.0

    def add(self, companion_ns: int, autopilot_ns: int, rtt_ns: int = 10**9) -> None:
        """Add a pair (with its round trip, ns) and refit."""
        self.samples.append((int(companion_ns), int(autopilot_ns), int(rtt_ns)))
        newest = self.samples[-1][0]
        while self.samples and newest - self.samples[0][0] > self.window_s * 1e9:
            self.samples.popleft()
        bins: dict[int, tuple[int, int, int]] = {}
        for sample in self.samples:
            key = sample[0] // 10**10
            if key not in bins or sample[2] < bins[key][2]:
                bins[key] = sample
        best = min(self.samples, key=lambda item: item[2])
        self._slope = 1.0
        if len(bins) >= 3:
            xs = np.array([c for c, _, _ in bins.values()], dtype=float)
            ys = np.array([a for _, a, _ in bins.values()], dtype=float)
            if np.ptp(xs) > 60e9:
                self._slope = float(np.polyfit(xs - xs[0], ys - ys[0], 1)[0])
        self._anchor_ns = best[0]
        self._offset_ns = float(best[1] - best[0])

    @property
    def ready(self) -> bool:
        """True once one pair has been seen."""
        return self._offset_ns is not None

    @property
    def offset_ns(self) -> float:
        """autopilot - companion at the best sample, ns."""
        return math.nan if self._offset_ns is None else self._offset_ns

    @property
    def drift_ppm(self) -> float:
        """Autopilot clock rate minus companion rate, parts per million (0 until known)."""
        return (self._slope - 1.0) * 1e6

    def to_autopilot_ns(self, companion_ns: int) -> int:
        """Return the autopilot time of a companion time."""
        if self._offset_ns is None:
            raise VehicleLinkError("no autopilot time yet (no TIMESYNC or SYSTEM_TIME)")
        return int(self._anchor_ns + self._offset_ns
                   + self._slope * (companion_ns - self._anchor_ns))

    def to_companion_ns(self, autopilot_ns: int) -> int:
        """Return the companion time of an autopilot time."""
        if self._offset_ns is None:
            raise VehicleLinkError("no autopilot time yet (no TIMESYNC or SYSTEM_TIME)")
        return int(self._anchor_ns
                   + (autopilot_ns - self._anchor_ns - self._offset_ns) / self._slope)
