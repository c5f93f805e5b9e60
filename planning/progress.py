"""A path follower's progress: the closest point near where it was, not the global nearest.

A path that doubles back (out along the dock axis, a hairpin, in along it) has two legs at
one place; the global nearest point jumps between them, and with it a follower's heading
reference and the distance left (a boat near the dock on the way out spun on the spot for
80 s, development docking seed 9).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from planning.path import ClosestPoint, Path

__all__ = ["PathProgress", "ProgressGains"]


@dataclass(frozen=True)
class ProgressGains:
    """Tuning of `PathProgress` (development seeds < 1000 only).

    Attributes:
        ahead_m: the search runs this far ahead of the last point, m.
        behind_m: a point at most this far behind it can win, m.
        regress_m: ... when it is this much nearer than the best point ahead, m.
        jump_m: the global nearest point wins when it is this much nearer still (the
            estimate moved the boat), m.
    """

    ahead_m: float = 0.5
    behind_m: float = 0.3
    regress_m: float = 0.02
    jump_m: float = 0.3


@dataclass
class PathProgress:
    """The arc length a follower has reached on its path (one per path: `reset` on a replan).

    Attributes:
        gains: the tuning.
        s_m: the last closest point's arc length, m (None before the first query).
    """

    gains: ProgressGains = field(default_factory=ProgressGains)
    s_m: float | None = None

    def reset(self) -> None:
        """Forget the progress (a new path)."""
        self.s_m = None

    def closest(self, path: Path, x_m: float, y_m: float, backing: bool = False
                ) -> ClosestPoint:
        """Return the follower's point on `path` and remember its arc length.

        Args:
            path: the path being followed.
            x_m, y_m: the follower's position in map, m.
            backing: the follower reverses along the path: a point behind needs no margin.
        """
        g = self.gains
        if self.s_m is None:
            best = path.closest_point(x_m, y_m)
        else:
            s_prev = self.s_m
            best = path.closest_point(x_m, y_m, (s_prev, s_prev + g.ahead_m))
            behind = path.closest_point(x_m, y_m, (s_prev - g.behind_m, s_prev))
            if behind.distance_m < best.distance_m - (0.0 if backing else g.regress_m):
                best = behind
            # The whole path is searched only when the windowed point is far enough off
            # for another part to be `jump_m` nearer (every control step calls this).
            if best.distance_m > g.jump_m:
                full = path.closest_point(x_m, y_m)
                if best.distance_m > full.distance_m + g.jump_m:
                    best = full
        self.s_m = best.s_m
        return best
