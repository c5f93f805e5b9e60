"""Stamped 3-D trajectories and the TUM file format (`t x y z qx qy qz qw`, seconds)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from slam.errors import TrajectoryError
from tags.frames import pose3_from_tq, quat_xyzw_from_rot
from tags.types import FloatArray, Pose3
from tags.yamlio import atomic_write_text

__all__ = ["TUM_HEADER", "Trajectory", "read_tum", "tum_row", "write_tum"]


@dataclass(frozen=True)
class Trajectory:
    """Poses of one frame in another over time (e.g. base_link in map).

    Attributes:
        stamps_ns: (N,) int64, strictly increasing, ns.
        positions_xyz: (N, 3) translations, m.
        orientations_quat_xyzw: (N, 4) unit quaternions (qx, qy, qz, qw).
    """

    stamps_ns: npt.NDArray[np.int64]
    positions_xyz: FloatArray
    orientations_quat_xyzw: FloatArray

    def __post_init__(self) -> None:
        n = len(self.stamps_ns)
        if self.positions_xyz.shape != (n, 3) or self.orientations_quat_xyzw.shape != (n, 4):
            raise TrajectoryError(
                f"trajectory arrays disagree: {n} stamps, positions {self.positions_xyz.shape},"
                f" orientations {self.orientations_quat_xyzw.shape}")

    def __len__(self) -> int:
        return len(self.stamps_ns)

    @property
    def stamps_s(self) -> FloatArray:
        """Stamps in seconds (float64)."""
        return np.asarray(self.stamps_ns, dtype=np.float64) * 1e-9

    @property
    def duration_s(self) -> float:
        """Time from the first to the last pose, s."""
        return float((self.stamps_ns[-1] - self.stamps_ns[0]) * 1e-9) if len(self) else 0.0

    def pose(self, index: int) -> Pose3:
        """Return pose `index` as a `gtsam.Pose3`."""
        return pose3_from_tq(self.positions_xyz[index], self.orientations_quat_xyzw[index])

    def poses(self) -> list[Pose3]:
        """Return all poses as `gtsam.Pose3`."""
        return [self.pose(i) for i in range(len(self))]

    @classmethod
    def from_poses(cls, stamps_ns: Sequence[int] | npt.NDArray[np.int64],
                   poses: Iterable[Pose3]) -> Trajectory:
        """Build a trajectory from stamps (ns) and `gtsam.Pose3` poses."""
        plist = list(poses)
        positions = np.array([np.asarray(p.translation()) for p in plist]).reshape(-1, 3)
        quats = np.array([quat_xyzw_from_rot(p.rotation().matrix()) for p in plist]).reshape(-1, 4)
        return cls(np.asarray(stamps_ns, dtype=np.int64), positions, quats)

    def slice(self, mask: npt.NDArray[np.bool_]) -> Trajectory:
        """Return the poses where `mask` is True."""
        return Trajectory(self.stamps_ns[mask], self.positions_xyz[mask],
                          self.orientations_quat_xyzw[mask])


def _stamp_ns(text: str) -> int:
    """Parse seconds as written ("1600000000.033333333" or "1.6e9") into exact ns."""
    if "e" in text.lower() or text.count(".") > 1:
        return round(float(text) * 1e9)
    whole, _, frac = text.partition(".")
    sign = -1 if whole.startswith("-") else 1
    frac_ns = int((frac + "000000000")[:9]) if frac else 0
    return sign * (abs(int(whole or "0")) * 1_000_000_000 + frac_ns)


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM trajectory file (`t x y z qx qy qz qw` per line; `#` comments).

    Rows must be in time order; exact duplicate stamps keep the first.

    Raises:
        TrajectoryError: naming the file and line of the first malformed row: wrong column
            count, text, NaN/inf, an implausible value (|x| > 1e7 m, a quaternion norm off
            [1e-3, 1e3]), a negative stamp or one so large it must be ms/us/ns, or a stamp
            earlier than the row before (two runs concatenated would interleave).
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise TrajectoryError(f"{p}: cannot read ({exc.strerror or exc})") from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        bad_line = raw.count(b"\n", 0, exc.start) + 1
        raise TrajectoryError(f"{p}: line {bad_line}: not UTF-8 text (byte "
                              f"0x{raw[exc.start]:02x} at offset {exc.start})") from None
    rows: list[list[float]] = []
    stamps: list[int] = []
    previous: tuple[int, int] | None = None  # (line, stamp ns) of the last row
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        parts = stripped.replace(",", " ").split()
        if len(parts) != 8:
            raise TrajectoryError(f"{p}: line {lineno}: expected 8 columns "
                                  f"(t x y z qx qy qz qw), got {len(parts)}")
        try:
            values = [float(v) for v in parts]
        except ValueError as exc:
            raise TrajectoryError(f"{p}: line {lineno}: not a number ({exc})") from exc
        _check_row(p, lineno, parts, values)
        stamp_ns = _stamp_ns(parts[0])
        if previous is not None and stamp_ns < previous[1]:
            raise TrajectoryError(f"{p}: line {lineno}: stamp {parts[0]} s is earlier than "
                                  f"line {previous[0]}'s; rows must be in time order")
        previous = (lineno, stamp_ns)
        rows.append(values)
        stamps.append(stamp_ns)
    if not rows:
        raise TrajectoryError(f"{p}: no poses")
    data = np.array(rows)
    stamps_ns = np.array(stamps, dtype=np.int64)
    keep = np.concatenate([[True], np.diff(stamps_ns) > 0])
    quats = data[keep, 4:8]
    norms = np.linalg.norm(quats, axis=1, keepdims=True)
    return Trajectory(stamps_ns[keep], data[keep, 1:4], quats / norms)


_COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
# Seconds since 1970 stay below 1e10 until the year 2286: a larger stamp is ms, us or ns.
_MAX_STAMP_S = 1e10
# Beyond UTM northings (1e7 m) a position is a unit or parsing mistake, not a pose.
_MAX_POSITION_M = 1e7


def _check_row(path: Path, lineno: int, parts: Sequence[str], values: Sequence[float]) -> None:
    """Refuse one TUM row whose numbers cannot be a pose (see `read_tum`)."""
    where = f"{path}: line {lineno}"
    for name, text, value in zip(_COLUMNS, parts, values, strict=True):
        if not math.isfinite(value):
            raise TrajectoryError(f"{where}: NaN or infinite value {name} = {text}")
    if values[0] < 0:
        raise TrajectoryError(f"{where}: stamp {parts[0]} s is negative")
    if values[0] > _MAX_STAMP_S:
        raise TrajectoryError(f"{where}: stamp {parts[0]} is not seconds (it looks like "
                              "milliseconds, microseconds or nanoseconds); TUM stamps are s")
    for name, text, value in zip(_COLUMNS[1:4], parts[1:4], values[1:4], strict=True):
        if abs(value) > _MAX_POSITION_M:
            raise TrajectoryError(f"{where}: {name} = {text} m is not a plausible position")
    norm = math.sqrt(sum(min(abs(v), 1e150) ** 2 for v in values[4:8]))
    if not 1e-3 <= norm <= 1e3:
        raise TrajectoryError(f"{where}: quaternion [{', '.join(parts[4:8])}] has norm "
                              f"{norm:g}; expected a unit quaternion qx qy qz qw")


def write_tum(path: str | Path, trajectory: Trajectory, header: str = "") -> None:
    """Write a TUM trajectory atomically (seconds with ns resolution)."""
    lines = [f"# {line}" for line in header.splitlines()] if header else []
    lines.append(TUM_HEADER)
    for i in range(len(trajectory)):
        lines.append(tum_row(int(trajectory.stamps_ns[i]), trajectory.positions_xyz[i],
                             trajectory.orientations_quat_xyzw[i]))
    atomic_write_text(path, "\n".join(lines) + "\n")


TUM_HEADER = "# t x y z qx qy qz qw"
"""The column comment every TUM file berth writes starts with."""


def tum_row(stamp_ns: int, xyz: Sequence[float] | FloatArray,
            quat_xyzw: Sequence[float] | FloatArray) -> str:
    """Return one TUM line (no newline): seconds with ns resolution, then x y z qx qy qz qw.

    Args:
        stamp_ns: the pose time, ns.
        xyz: position, m.
        quat_xyzw: orientation quaternion, scalar last.

    Returns:
        The line `write_tum` writes (streamed writers use it too: one format, one home).
    """
    s, ns = divmod(int(stamp_ns), 1_000_000_000)
    x, y, z = (float(v) for v in xyz)
    qx, qy, qz, qw = (float(v) for v in quat_xyzw)
    return f"{s}.{ns:09d} {x:.9f} {y:.9f} {z:.9f} {qx:.9f} {qy:.9f} {qz:.9f} {qw:.9f}"

