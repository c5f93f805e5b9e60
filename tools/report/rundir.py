"""Read (and write) replay output directories, tolerantly.

A run directory, as `berth replay --out DIR` writes it:

    estimate.tum   the estimate, TUM (`t x y z qx qy qz qw`, s). Required.
    metrics.json   one object; the report reads (all optional): `estimator`, `mode`,
                   `frames`, `imu_samples`, `tag_observations`, `observations_rejected`,
                   `duration_s`, `wall_s`, `realtime_factor`, `update_ms` {median, p99,
                   max}, `matched_poses`, `ape_translation_m` / `ape_rotation_deg` (evo's
                   seven statistics), `max_error_1s_window_m`, `world` (path to
                   world.yaml; else world.yaml in DIR, DIR/.. or beside the bag is used), `bag`
                   (a path or a list of paths),
                   `truth` (path to the truth TUM used), and if present `alignment`
                   (none|se2|se3|sim3), `t_offset_s` and `fused_intervals_ns` (held-out
                   scoring), which the report reuses. Unknown keys are kept.
    truth.tum      a copy of the reference (else `metrics["truth"]` is tried).
    health.csv     header `t_s,accepted,rejected,rejected_flip,lost,update_ms,reinitialised`,
                   one row per camera frame. `t_s` is on the bag clock of estimate.tum; values below
                   1e6 s are read as seconds since the first estimate pose. Extra columns
                   are ignored, missing ones read as zero.

Relative paths inside metrics.json are resolved against the run directory first, then
the current directory. Everything but estimate.tum may be missing: the report says so.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from slam.trajectory import Trajectory, read_tum, write_tum
from tags.types import FloatArray
from tags.yamlio import atomic_write_text
from tools.report.errors import ReportError

__all__ = ["HEALTH_COLUMNS", "Health", "RunDir", "bag_names", "health_row", "read_health_csv",
           "read_run_dir", "write_health_csv", "write_run_dir"]

HEALTH_COLUMNS = ("t_s", "accepted", "rejected", "rejected_flip", "lost", "update_ms",
                  "reinitialised")
"""Columns of health.csv, in order."""

_RELATIVE_T_LIMIT_S = 1e6


@dataclass(frozen=True)
class Health:
    """Per-camera-frame estimator health (health.csv).

    Attributes:
        t_s: (N,) frame time on the trajectories' clock, s.
        accepted: (N,) tag observations accepted in the frame.
        rejected: (N,) observations rejected (any reason, flips included).
        rejected_flip: (N,) observations rejected as the wrong planar-pose solution.
        lost: (N,) True while the estimator reported itself lost.
        update_ms: (N,) estimator update time for the frame, ms.
        reinitialised: (N,) True where the estimator restarted from the frame's own PnP
            (None when the file predates the column: all False).
    """

    t_s: FloatArray
    accepted: npt.NDArray[np.int64]
    rejected: npt.NDArray[np.int64]
    rejected_flip: npt.NDArray[np.int64]
    lost: npt.NDArray[np.bool_]
    update_ms: FloatArray
    reinitialised: npt.NDArray[np.bool_] | None = None

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True)
class RunDir:
    """One replay output directory, as read.

    Attributes:
        path: the directory.
        estimate: estimate.tum.
        metrics: metrics.json ({} if missing).
        truth: truth.tum (or the file metrics.json names), None if there is none.
        health: health.csv, None if missing.
        world_path: the world.yaml named in metrics.json, if it exists.
        notes: what was missing or odd, one line each (shown in the report).
    """

    path: Path
    estimate: Trajectory
    metrics: Mapping[str, Any] = field(default_factory=dict)
    truth: Trajectory | None = None
    health: Health | None = None
    world_path: Path | None = None
    notes: tuple[str, ...] = ()

    @property
    def estimator(self) -> str:
        """The estimator name (metrics.json `estimator`, else the directory name)."""
        return str(self.metrics.get("estimator") or self.path.name)

    @property
    def mode(self) -> str:
        """The estimator mode (`online`, `smoother`), or '' if unknown."""
        return str(self.metrics.get("mode") or "")

    @property
    def label(self) -> str:
        """A short label: metrics.json `label`, else estimator (mode) and the directory name."""
        if self.metrics.get("label"):
            return str(self.metrics["label"])
        base = self.estimator + (f" ({self.mode})" if self.mode else "")
        return base if self.path.name in (self.estimator, "") else f"{base} — {self.path.name}"


def read_health_csv(path: str | Path, t0_s: float = 0.0) -> Health:
    """Read health.csv.

    Args:
        path: the file.
        t0_s: added to `t_s` when the file holds times relative to the run start, s.

    Returns:
        The health record.

    Raises:
        ReportError: if the file cannot be read, lacks `t_s`, or holds non-numbers.
    """
    p = Path(path)
    try:
        with p.open(newline="", encoding="utf-8") as handle:
            reader = csv.DictReader(handle)
            if reader.fieldnames is None or "t_s" not in reader.fieldnames:
                raise ReportError(f"{p}: no `t_s` column (expected header "
                                  f"{','.join(HEALTH_COLUMNS)})")
            rows = list(reader)
    except OSError as exc:
        raise ReportError(f"{p}: cannot read ({exc.strerror or exc})") from exc
    columns: dict[str, list[float]] = {name: [] for name in HEALTH_COLUMNS}
    for lineno, row in enumerate(rows, start=2):
        for name in HEALTH_COLUMNS:
            text = (row.get(name) or "").strip()
            try:
                value = _cell(text)
            except ValueError as exc:
                raise ReportError(f"{p}: line {lineno}: {name}: not a number ({text!r})") from exc
            columns[name].append(value)
    t = np.asarray(columns["t_s"], dtype=np.float64)
    if len(t) and np.nanmax(np.abs(t)) < _RELATIVE_T_LIMIT_S:
        t = t + t0_s
    return Health(
        t_s=t,
        accepted=np.nan_to_num(np.asarray(columns["accepted"])).astype(np.int64),
        rejected=np.nan_to_num(np.asarray(columns["rejected"])).astype(np.int64),
        rejected_flip=np.nan_to_num(np.asarray(columns["rejected_flip"])).astype(np.int64),
        lost=np.nan_to_num(np.asarray(columns["lost"])) != 0,
        update_ms=np.asarray(columns["update_ms"], dtype=np.float64),
        reinitialised=np.nan_to_num(np.asarray(columns["reinitialised"])) != 0,
    )


def _cell(text: str) -> float:
    lowered = text.lower()
    if lowered in ("", "nan"):
        return 0.0 if lowered == "" else math.nan
    if lowered in ("true", "false"):
        return 1.0 if lowered == "true" else 0.0
    return float(text)


def read_run_dir(path: str | Path) -> RunDir:
    """Read a replay output directory (see the module docstring for the format).

    Args:
        path: the directory.

    Returns:
        The run; missing optional parts are None and listed in `notes`.

    Raises:
        ReportError: if the directory or its estimate.tum is missing, or metrics.json is
            not a JSON object.
        TrajectoryError: if estimate.tum or truth.tum is malformed.
    """
    root = Path(path)
    if not root.is_dir():
        raise ReportError(f"{root}: not a directory (expected a `berth replay --out` folder)")
    estimate_path = root / "estimate.tum"
    if not estimate_path.exists():
        raise ReportError(f"{root}: no estimate.tum (is this a `berth replay --out` folder?)")
    estimate = read_tum(estimate_path)
    notes: list[str] = []
    metrics: dict[str, Any] = {}
    metrics_path = root / "metrics.json"
    if metrics_path.exists():
        try:
            loaded = json.loads(metrics_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ReportError(f"{metrics_path}: not valid JSON ({exc})") from exc
        if not isinstance(loaded, dict):
            raise ReportError(f"{metrics_path}: expected a JSON object")
        metrics = loaded
    else:
        notes.append("no metrics.json: estimator named after the folder")
    truth: Trajectory | None = None
    truth_path = root / "truth.tum"
    if not truth_path.exists() and metrics.get("truth"):
        truth_path = _resolve(root, str(metrics["truth"])) or truth_path
    if truth_path.exists():
        truth = read_tum(truth_path)
    else:
        notes.append("no truth.tum: no errors can be computed")
    health: Health | None = None
    health_path = root / "health.csv"
    if health_path.exists():
        health = read_health_csv(health_path, t0_s=float(estimate.stamps_s[0]))
    else:
        notes.append("no health.csv: rejected observations and flips not marked")
    world_path = _find_world(root, metrics, notes)
    return RunDir(root, estimate, metrics, truth, health, world_path, tuple(notes))


def _find_world(root: Path, metrics: Mapping[str, Any], notes: list[str]) -> Path | None:
    # metrics.json `world` first; else a world.yaml in the run folder, its parent, or beside
    # the bag (where `berth sim` writes one).
    if metrics.get("world"):
        found = _resolve(root, str(metrics["world"]))
        if found is None:
            notes.append(f"world {metrics['world']} not found: plan view without pool and tags")
        return found
    candidates = [root / "world.yaml", root.parent / "world.yaml"]
    for name in bag_names(metrics):
        bag = _resolve(root, name)
        if bag is not None:
            candidates.append((bag if bag.is_dir() else bag.parent) / "world.yaml")
    return next((c for c in candidates if c.exists()), None)


def bag_names(metrics: Mapping[str, Any]) -> list[str]:
    """Return the bag path(s) of metrics.json `bag` (one string or a list of them)."""
    raw = metrics.get("bag")
    if not raw:
        return []
    return [str(b) for b in raw] if isinstance(raw, (list, tuple)) else [str(raw)]


def _resolve(root: Path, name: str) -> Path | None:
    candidate = Path(name)
    for option in ((candidate,) if candidate.is_absolute() else (root / candidate, candidate)):
        if option.exists():
            return option
    return None


def write_health_csv(path: str | Path, health: Health) -> None:
    """Write health.csv atomically (the format `read_health_csv` reads)."""
    lines = [",".join(HEALTH_COLUMNS)]
    for k in range(len(health)):
        lines.append(health_row(float(health.t_s[k]), int(health.accepted[k]),
                                int(health.rejected[k]), int(health.rejected_flip[k]),
                                bool(health.lost[k]), float(health.update_ms[k]),
                                health.reinitialised is not None
                                and bool(health.reinitialised[k])))
    atomic_write_text(path, "\n".join(lines) + "\n")


def health_row(t_s: float, accepted: int, rejected: int, rejected_flip: int, lost: bool,
               update_ms: float, reinitialised: bool) -> str:
    """Return one health.csv line (no newline), in `HEALTH_COLUMNS` order.

    The one formatter of the row: `write_health_csv` and the streamed writer of
    `berth replay` (tools.replay.stream) both use it.
    """
    return (f"{t_s:.9f},{accepted},{rejected},{rejected_flip},{int(lost)},{update_ms:.3f},"
            f"{int(reinitialised)}")


def write_run_dir(path: str | Path, estimate: Trajectory, metrics: Mapping[str, Any], *,
                  truth: Trajectory | None = None, health: Health | None = None) -> Path:
    """Write a run directory in the format `read_run_dir` reads.

    Args:
        path: the directory (created).
        estimate: written as estimate.tum.
        metrics: written as metrics.json (sorted keys, indented).
        truth: written as truth.tum when given.
        health: written as health.csv when given.

    Returns:
        The directory.
    """
    root = Path(path)
    root.mkdir(parents=True, exist_ok=True)
    write_tum(root / "estimate.tum", estimate)
    atomic_write_text(root / "metrics.json", json.dumps(dict(metrics), indent=2, sort_keys=True)
                      + "\n")
    if truth is not None:
        write_tum(root / "truth.tum", truth)
    if health is not None:
        write_health_csv(root / "health.csv", health)
    return root

