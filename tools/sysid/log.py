"""Read and write the logs `berth sysid` fits: a plain CSV, or a `berth dock-sim` run.

Plain CSV (one header line, comma-separated, one row per stamp; `berth sysid --excite`
writes it):

    t_s                        time, s, increasing (battery running time unless
                               --battery-elapsed says otherwise)
    x_m, y_m, psi_rad          base_link pose in map (heading CCW from +x); leave the three
                               cells empty on rows that carry only a command
    throttle_left, throttle_right   motor commands in [-1, 1], held until the next row
                               that has them (motor gains are then fitted), or
    thrust_left_n, thrust_right_n   thrusts, N (only drag and current are fitted)
    contact                    optional: nonzero where the hull touched a wall (those
                               poses are dropped and no segment spans them)

A `berth dock-sim --estimator ... --out DIR` run is read from DIR/commands.csv, which has
these columns plus the estimate (`est_x_m`, `est_y_m`, `est_psi_rad`: `--pose estimate`).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from control.sysid import InputKind, SysidLog
from tags.yamlio import atomic_write_text
from tools.errors import ToolError

__all__ = ["POSE_COLUMNS", "SysidLogError", "read_log", "write_log"]

POSE_COLUMNS = {"truth": ("x_m", "y_m", "psi_rad"),
                "estimate": ("est_x_m", "est_y_m", "est_psi_rad")}
INPUT_COLUMNS = {InputKind.THROTTLE: ("throttle_left", "throttle_right"),
                 InputKind.THRUST: ("thrust_left_n", "thrust_right_n")}
MIN_POSES = 8


class SysidLogError(ToolError):
    """A sysid log is missing, empty, lacks a column or holds a value that is not a number."""


def _number(text: str, path: Path, line: int, column: str) -> float:
    if text.strip() == "":
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise SysidLogError(f"{path} line {line}: {text!r} in column {column!r} is not a "
                            "number") from None


def _read_rows(path: Path, pose: str, kind: InputKind | None
               ) -> tuple[list[list[float]], InputKind]:
    """Return the rows (t, pose x3, command x2, contact) and the input kind."""
    with path.open(newline="") as stream:
        reader = csv.reader(stream)
        header = next(reader, None)
        if header is None or not any(cell.strip() for cell in header):
            raise SysidLogError(f"{path}: empty file (expected a header line)")
        names = [cell.strip() for cell in header]
        if kind is None:
            kind = InputKind.THROTTLE if set(INPUT_COLUMNS[InputKind.THROTTLE]) <= set(
                names) else InputKind.THRUST
        wanted = ("t_s", *POSE_COLUMNS[pose], *INPUT_COLUMNS[kind])
        for column in wanted:
            if column not in names:
                raise SysidLogError(f"{path}: missing column {column!r} (has: "
                                    f"{', '.join(names)})")
        index = [names.index(column) for column in wanted]
        contact_index = names.index("contact") if "contact" in names else None
        rows: list[list[float]] = []
        for line, cells in enumerate(reader, start=2):
            if not cells or not any(cell.strip() for cell in cells):
                continue
            if len(cells) != len(names):
                raise SysidLogError(f"{path} line {line}: {len(cells)} cells, header has "
                                    f"{len(names)}")
            values = [_number(cells[i], path, line, column) for i, column in zip(
                index, wanted, strict=True)]
            contact = 0.0 if contact_index is None else _number(
                cells[contact_index], path, line, "contact")
            rows.append([*values, 0.0 if math.isnan(contact) else contact])
    return rows, kind


def read_log(path: str | Path, pose: str = "truth", kind: InputKind | None = None,
             pose_rate_hz: float | None = None, battery_t0_s: float = 0.0) -> SysidLog:
    """Read a plain sysid CSV or a dock-sim run directory.

    Args:
        path: the CSV, or a dock-sim --out directory (its commands.csv).
        pose: "truth" (x_m, y_m, psi_rad) or "estimate" (est_*).
        kind: which command columns to use (None: throttles if present, else thrusts).
        pose_rate_hz: keep poses at about this rate (None: all).
        battery_t0_s: battery running time at t_s = 0, s.

    Returns:
        The log.

    Raises:
        SysidLogError: one line naming the file and what is wrong with it.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "commands.csv"
    if not path.is_file():
        raise SysidLogError(f"{path}: no such file")
    if pose not in POSE_COLUMNS:
        raise SysidLogError(f"pose source must be one of {sorted(POSE_COLUMNS)}, got {pose!r}")
    try:
        rows, kind = _read_rows(path, pose, kind)
    except UnicodeDecodeError as exc:
        raise SysidLogError(f"{path}: not a text CSV ({exc.reason} at byte {exc.start})") \
            from exc
    except csv.Error as exc:
        raise SysidLogError(f"{path}: unreadable CSV ({exc})") from exc
    if not rows:
        raise SysidLogError(f"{path}: no data rows after the header")
    table = np.array(rows)
    t = table[:, 0]
    bad = np.isnan(t) | np.r_[False, ~(np.diff(t) > 0)]
    if np.any(bad):
        raise SysidLogError(f"{path}: data row {int(np.flatnonzero(bad)[0]) + 1}: t_s must be "
                            "a number and increase")
    touched = table[:, 6] != 0
    has_pose = ~np.isnan(table[:, 1:4]).any(axis=1) & ~touched
    has_command = ~np.isnan(table[:, 4:6]).any(axis=1)
    pose_rows = np.flatnonzero(has_pose)
    if pose_rate_hz is not None and len(pose_rows):
        kept, last = [], -math.inf
        for i in pose_rows:
            if t[i] >= last + 1.0 / pose_rate_hz - 1e-6:
                kept.append(i)
                last = t[i]
        pose_rows = np.array(kept, dtype=int)
    if len(pose_rows) < MIN_POSES:
        raise SysidLogError(f"{path}: only {len(pose_rows)} poses (columns "
                            f"{', '.join(POSE_COLUMNS[pose])}); need at least {MIN_POSES}")
    if not has_command.any():
        raise SysidLogError(f"{path}: no row has both {' and '.join(INPUT_COLUMNS[kind])}")
    return SysidLog(pose_t_s=t[pose_rows], x_m=table[pose_rows, 1], y_m=table[pose_rows, 2],
                    psi_rad=table[pose_rows, 3], command_t_s=t[has_command],
                    left=table[has_command, 4], right=table[has_command, 5], kind=kind,
                    battery_t0_s=battery_t0_s, breaks_t_s=t[touched])


def write_log(path: str | Path, log: SysidLog) -> None:
    """Write a log as the plain CSV (poses and commands merged by stamp), atomically."""
    stamps = np.union1d(np.round(log.pose_t_s, 9), np.round(log.command_t_s, 9))
    pose_at = {round(float(t), 9): i for i, t in enumerate(log.pose_t_s)}
    command_at = {round(float(t), 9): i for i, t in enumerate(log.command_t_s)}
    left_name, right_name = INPUT_COLUMNS[log.kind]
    lines = [",".join(("t_s", "x_m", "y_m", "psi_rad", left_name, right_name))]
    for t in stamps:
        key = round(float(t), 9)
        i, j = pose_at.get(key), command_at.get(key)
        pose = ("", "", "") if i is None else (f"{log.x_m[i]:.6f}", f"{log.y_m[i]:.6f}",
                                               f"{log.psi_rad[i]:.6f}")
        command = ("", "") if j is None else (f"{log.left[j]:.6g}", f"{log.right[j]:.6g}")
        lines.append(",".join((f"{t:.4f}", *pose, *command)))
    atomic_write_text(Path(path), "\n".join(lines) + "\n")
