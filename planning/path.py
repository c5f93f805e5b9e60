"""A planar path: samples (x, y, heading) in map with arc length, curvature and queries.

Paths are what planners publish and controllers follow (the thesis's [x_d, y_d, theta_d]
array). Headings are the path tangent, CCW from map +x; curvature is d(heading)/ds, 1/m,
positive when the path turns left (CCW).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path as FilePath

import numpy as np

from planning.errors import PlanningError
from tags.frames import wrap_angle
from tags.types import FloatArray
from tags.yamlio import atomic_write_text

__all__ = ["ClosestPoint", "Path", "circle_path", "load_path_csv", "save_path_csv",
           "straight_path"]

_CSV_HEADER = "x_m,y_m,heading_rad"


@dataclass(frozen=True)
class ClosestPoint:
    """Where a query point projects onto a path.

    Attributes:
        s_m: arc length of the projection, m.
        x_m, y_m: the projected point in map, m.
        heading_rad: path tangent there, rad.
        curvature_1pm: path curvature there, 1/m.
        distance_m: distance from the query to the path, m (>= 0).
        signed_distance_m: the same, positive when the query lies left of the path.
    """

    s_m: float
    x_m: float
    y_m: float
    heading_rad: float
    curvature_1pm: float
    distance_m: float
    signed_distance_m: float


@dataclass(frozen=True, eq=False)
class Path:
    """A sampled path in map.

    Attributes:
        x_m, y_m: (N,) sample positions, m (N >= 2, consecutive samples distinct).
        heading_rad: (N,) path tangent at each sample, rad (CCW from map +x).
    """

    x_m: FloatArray
    y_m: FloatArray
    heading_rad: FloatArray
    s_m: FloatArray = field(init=False, repr=False)
    curvature_1pm: FloatArray = field(init=False, repr=False)
    # Segment vectors and squared lengths, cached for closest_point (called every control
    # step of a docking run).
    _dx: FloatArray = field(init=False, repr=False, compare=False)
    _dy: FloatArray = field(init=False, repr=False, compare=False)
    _seg_len2: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        x = np.asarray(self.x_m, dtype=float)
        y = np.asarray(self.y_m, dtype=float)
        heading = np.asarray(self.heading_rad, dtype=float)
        if x.ndim != 1 or x.shape != y.shape or x.shape != heading.shape or len(x) < 2:
            raise PlanningError(f"a path needs >= 2 samples of x, y, heading of one length; "
                                f"got shapes {x.shape}, {y.shape}, {heading.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))
                and np.all(np.isfinite(heading))):
            raise PlanningError("path samples must be finite")
        ds = np.hypot(np.diff(x), np.diff(y))
        if np.any(ds <= 1e-12):
            raise PlanningError("consecutive path samples must be distinct")
        s = np.concatenate([[0.0], np.cumsum(ds)])
        # kappa = d(heading)/ds on the unwrapped heading; central differences inside.
        curvature = np.gradient(np.unwrap(heading), s)
        object.__setattr__(self, "x_m", x)
        object.__setattr__(self, "y_m", y)
        object.__setattr__(self, "heading_rad", np.asarray(wrap_angle(heading), dtype=float))
        object.__setattr__(self, "s_m", s)
        object.__setattr__(self, "curvature_1pm", curvature)
        dx, dy = np.diff(x), np.diff(y)
        object.__setattr__(self, "_dx", dx)
        object.__setattr__(self, "_dy", dy)
        object.__setattr__(self, "_seg_len2", dx * dx + dy * dy)

    def __len__(self) -> int:
        return len(self.x_m)

    @property
    def length_m(self) -> float:
        """Total arc length, m."""
        return float(self.s_m[-1])

    @property
    def end_pose(self) -> tuple[float, float, float]:
        """(x m, y m, heading rad) of the last sample."""
        return float(self.x_m[-1]), float(self.y_m[-1]), float(self.heading_rad[-1])

    def point_at(self, s_m: float) -> tuple[float, float, float, float]:
        """Return (x m, y m, heading rad, curvature 1/m) at arc length `s_m` (clamped).

        Position is interpolated linearly between samples; heading on the shorter arc.
        """
        s = min(max(s_m, 0.0), self.length_m)
        i = min(max(int(np.searchsorted(self.s_m, s, side="right")) - 1, 0), len(self) - 2)
        t = (s - self.s_m[i]) / (self.s_m[i + 1] - self.s_m[i])
        x = self.x_m[i] + t * (self.x_m[i + 1] - self.x_m[i])
        y = self.y_m[i] + t * (self.y_m[i + 1] - self.y_m[i])
        dh = float(wrap_angle(self.heading_rad[i + 1] - self.heading_rad[i]))
        heading = float(wrap_angle(self.heading_rad[i] + t * dh))
        kappa = self.curvature_1pm[i] + t * (self.curvature_1pm[i + 1] - self.curvature_1pm[i])
        return float(x), float(y), heading, float(kappa)

    def closest_point(self, x_m: float, y_m: float,
                      s_range_m: tuple[float, float] | None = None) -> ClosestPoint:
        """Return the point of the path nearest to (x, y) (the thesis's min-norm search).

        Every segment is tested, so the result is the global minimum; ties keep the
        earliest arc length.

        Args:
            x_m, y_m: the query point in map, m.
            s_range_m: only the segments overlapping this arc-length window (a
                follower's progress: a path that doubles back on itself has two legs at
                one place, and the global nearest can be the other one). None: all.
        """
        x0, y0 = self.x_m[:-1], self.y_m[:-1]
        dx, dy, seg_len2 = self._dx, self._dy, self._seg_len2
        if s_range_m is not None:
            lo = min(len(self) - 2,
                     max(0, int(np.searchsorted(self.s_m, s_range_m[0], side="right")) - 1))
            hi = min(len(self) - 1, max(lo + 1, int(np.searchsorted(self.s_m, s_range_m[1]))))
            window = slice(lo, hi)
            x0, y0, dx, dy, seg_len2 = x0[window], y0[window], dx[window], dy[window], \
                seg_len2[window]
        else:
            lo = 0
        # Projection parameter of the query on each segment, clamped to the segment.
        t = np.clip(((x_m - x0) * dx + (y_m - y0) * dy) / seg_len2, 0.0, 1.0)
        px, py = x0 + t * dx, y0 + t * dy
        dist2 = (x_m - px) ** 2 + (y_m - py) ** 2
        j = int(np.argmin(dist2))
        i = lo + j
        s = float(self.s_m[i] + t[j] * math.sqrt(seg_len2[j]))
        _, _, heading, kappa = self.point_at(s)
        distance = math.sqrt(float(dist2[j]))
        # Left of the tangent is positive: z of tangent x (query - point).
        cross = math.cos(heading) * (y_m - py[j]) - math.sin(heading) * (x_m - px[j])
        return ClosestPoint(s, float(px[j]), float(py[j]), heading, kappa, distance,
                            math.copysign(distance, cross) if distance > 0 else 0.0)

    def look_ahead(self, s_m: float, ahead_m: float) -> tuple[float, float]:
        """Return the (x, y) point `ahead_m` of arc length past `s_m`.

        Past the end the path is extended straight along its final heading, so a
        follower near the end still sees a point ahead of it on the approach line.
        """
        target = s_m + ahead_m
        x, y, heading, _ = self.point_at(target)
        beyond = target - self.length_m
        if beyond > 0:
            x, y = x + beyond * math.cos(heading), y + beyond * math.sin(heading)
        return x, y

    def resampled(self, spacing_m: float) -> Path:
        """Return the path resampled at (about) uniform arc-length spacing."""
        if spacing_m <= 0:
            raise PlanningError(f"spacing must be > 0 m, got {spacing_m}")
        count = max(2, math.ceil(self.length_m / spacing_m) + 1)
        points = [self.point_at(s) for s in np.linspace(0.0, self.length_m, count)]
        return Path(np.array([p[0] for p in points]), np.array([p[1] for p in points]),
                    np.array([p[2] for p in points]))


def straight_path(start_xy_m: tuple[float, float], end_xy_m: tuple[float, float],
                  spacing_m: float = 0.01) -> Path:
    """Return a straight path from start to end (the thesis's straight-line test runs).

    Raises:
        PlanningError: if start and end coincide.
    """
    (x0, y0), (x1, y1) = start_xy_m, end_xy_m
    length = math.hypot(x1 - x0, y1 - y0)
    if length <= 1e-9:
        raise PlanningError("a straight path needs distinct start and end points")
    count = max(2, math.ceil(length / spacing_m) + 1)
    t = np.linspace(0.0, 1.0, count)
    heading = math.atan2(y1 - y0, x1 - x0)
    return Path(x0 + t * (x1 - x0), y0 + t * (y1 - y0), np.full(count, heading))


def circle_path(centre_xy_m: tuple[float, float], radius_m: float, start_angle_rad: float = 0.0,
                sweep_rad: float = 2.0 * math.pi, spacing_m: float = 0.01) -> Path:
    """Return a circular arc; positive `sweep_rad` runs CCW (left turns, kappa = +1/R).

    Raises:
        PlanningError: if the radius or the sweep is zero.
    """
    if radius_m <= 0 or sweep_rad == 0:
        raise PlanningError("a circle path needs radius > 0 and a nonzero sweep")
    count = max(3, math.ceil(radius_m * abs(sweep_rad) / spacing_m) + 1)
    angle = start_angle_rad + np.linspace(0.0, sweep_rad, count)
    cx, cy = centre_xy_m
    heading = angle + math.copysign(0.5 * math.pi, sweep_rad)
    return Path(cx + radius_m * np.cos(angle), cy + radius_m * np.sin(angle), heading)


def save_path_csv(path: str | FilePath, trajectory: Path) -> None:
    """Write a path as CSV (`x_m,y_m,heading_rad`, one sample a row), atomically."""
    rows = [_CSV_HEADER] + [f"{x:.6f},{y:.6f},{h:.6f}" for x, y, h in
                            zip(trajectory.x_m, trajectory.y_m, trajectory.heading_rad)]
    atomic_write_text(path, "\n".join(rows) + "\n")


def load_path_csv(path: str | FilePath) -> Path:
    """Read a path CSV written by `save_path_csv`.

    Raises:
        PlanningError: naming the file and line when it is missing or malformed.
    """
    try:
        lines = FilePath(path).read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise PlanningError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    values: list[tuple[float, float, float]] = []
    for lineno, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#") or text == _CSV_HEADER:
            continue
        parts = text.split(",")
        try:
            x, y, h = (float(p) for p in parts)
        except ValueError as exc:
            raise PlanningError(f"{path}: line {lineno}: expected x_m,y_m,heading_rad") from exc
        values.append((x, y, h))
    data = np.array(values, dtype=float).reshape(-1, 3)
    try:
        return Path(data[:, 0], data[:, 1], data[:, 2])
    except PlanningError as exc:
        raise PlanningError(f"{path}: {exc}") from exc
