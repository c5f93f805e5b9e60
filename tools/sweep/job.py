"""Sweep job files: a YAML grid of docking runs or bag replays, expanded into items.

An item is a JSON-able dict with a unique `key`; the same dict is what both executors ship
to a worker, so a result depends only on the item (its seed is in it), never on where or in
which order it ran.

Docking job (every estimator x drift x start; starts drawn as `berth dock-mc` draws them)::

    kind: docking
    seed: 7                  # dock-mc --seed (< 1000 development)
    starts: 3                # dock-mc --starts, per drift
    drifts_mps: [0.0, 0.1]   # dock-mc --max-drift values
    estimators: [truth, fg]
    duration_s: 60

Replay job (every bag x setting; bags are paths or globs relative to the job file)::

    kind: replay
    bags: [../pool_docking/run.bag]
    settings:
      - {estimator: fg, detections: precomputed}
      - {estimator: ekf, detections: precomputed, mode: online}
"""

from __future__ import annotations

import glob
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tags.errors import BerthError

__all__ = ["REPLAY_SETTINGS", "Job", "JobError", "load_job", "parse_job"]

ESTIMATORS = ("truth", "fg", "ekf", "pnp")
REPLAY_SETTINGS = ("estimator", "mode", "tag_factor", "kernel", "use_imu", "detections",
                   "platform", "max_duration_s", "corner_offset_px")
"""Keys a replay setting may have (the `berth replay` options of the same names)."""


class JobError(BerthError):
    """A sweep job file is malformed."""


@dataclass(frozen=True)
class Job:
    """An expanded sweep job: its kind and its items (each a JSON-able dict with a key)."""

    kind: str
    items: tuple[dict[str, Any], ...]


def load_job(path: Path) -> Job:
    """Return the job in a YAML file, relative paths resolved beside it.

    Raises:
        JobError: unreadable file, unknown kind or key, bad values, no items.
    """
    from tags.yamlio import load_yaml

    try:
        data = load_yaml(path)
    except OSError as exc:
        raise JobError(f"cannot read the job {path}: {exc.strerror}") from exc
    if not isinstance(data, Mapping):
        raise JobError(f"{path}: expected a mapping with a 'kind'")
    return parse_job(data, base_dir=path.parent, name=str(path))


def parse_job(data: Mapping[str, Any], base_dir: Path, name: str = "job") -> Job:
    """Return the job described by `data` (a parsed job file)."""
    kind = data.get("kind")
    if kind == "docking":
        items = _docking_items(data, base_dir, name)
    elif kind == "replay":
        items = _replay_items(data, base_dir, name)
    else:
        raise JobError(f"{name}: kind must be 'docking' or 'replay', got {kind!r}")
    if not items:
        raise JobError(f"{name}: the job has no items")
    keys = [item["key"] for item in items]
    if len(set(keys)) != len(keys):
        raise JobError(f"{name}: two items have the same key (a bag or setting listed twice?)")
    return Job(kind, tuple(items))


def _check_keys(data: Mapping[str, Any], allowed: tuple[str, ...], name: str) -> None:
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise JobError(f"{name}: unknown key(s) {', '.join(unknown)}; "
                       f"expected {', '.join(allowed)}")


def _number(data: Mapping[str, Any], key: str, default: float, name: str, *,
            minimum: float = 0.0, strict: bool = True) -> float:
    value = data.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise JobError(f"{name}: {key} must be a number, got {value!r}")
    if not (value > minimum if strict else value >= minimum) or value != value:
        raise JobError(f"{name}: {key} must be {'>' if strict else '>='} {minimum:g}, "
                       f"got {value}")
    return float(value)


def _docking_items(data: Mapping[str, Any], base_dir: Path, name: str) -> list[dict[str, Any]]:
    from control.boat import load_boat
    from planning.world import default_dataset_dir, load_world
    from tools.docking.montecarlo import McConfig, sample_runs

    _check_keys(data, ("kind", "seed", "starts", "drifts_mps", "estimators", "duration_s",
                       "world", "boat"), name)
    seed = data.get("seed", 0)
    starts = data.get("starts", 3)
    for key, value in (("seed", seed), ("starts", starts)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (key == "starts"):
            raise JobError(f"{name}: {key} must be a whole number >= {int(key == 'starts')}, "
                           f"got {value!r}")
    duration_s = _number(data, "duration_s", 90.0, name)
    drifts = data.get("drifts_mps", [0.1])
    estimators = data.get("estimators", ["fg"])
    if not isinstance(drifts, list) or not drifts:
        raise JobError(f"{name}: drifts_mps must be a non-empty list of m/s")
    if not isinstance(estimators, list) or not estimators or any(
            e not in ESTIMATORS for e in estimators):
        raise JobError(f"{name}: estimators must be a list of {', '.join(ESTIMATORS)}, "
                       f"got {estimators!r}")
    dataset = default_dataset_dir()
    world_path = Path(os.path.normpath(base_dir / data["world"])) if "world" in data else (
        dataset / "world.yaml")
    boat_path = Path(os.path.normpath(base_dir / data["boat"])) if "boat" in data else (
        dataset / "boat.yaml")
    world = load_world(world_path)
    boat = load_boat(boat_path)
    items: list[dict[str, Any]] = []
    for drift in drifts:
        max_drift = _number({"drift": drift}, "drift", 0.0, name, strict=False)
        if max_drift > 0.5:
            raise JobError(f"{name}: drifts_mps must be <= 0.5 m/s, got {drift}")
        # The starts of one drift are dock-mc's for the same --seed and --max-drift, and
        # shared by every estimator, so estimators are compared on the same starts.
        specs = sample_runs(McConfig(starts=starts, seed=seed, max_drift_mps=max_drift),
                            world, boat)
        for estimator in estimators:
            for spec in specs:
                items.append({
                    "key": f"dock/{estimator}/drift{max_drift:g}/start{spec.index}",
                    "kind": "docking", "estimator": estimator, "max_drift_mps": max_drift,
                    "index": spec.index, "start": list(spec.start),
                    "current_mps": list(spec.current_mps), "seed": spec.seed,
                    "duration_s": duration_s, "world": str(world_path),
                    "boat": str(boat_path)})
    return items


def _replay_items(data: Mapping[str, Any], base_dir: Path, name: str) -> list[dict[str, Any]]:
    _check_keys(data, ("kind", "bags", "settings", "world", "camera", "boat"), name)
    patterns = data.get("bags")
    if isinstance(patterns, str):
        patterns = [patterns]
    if not isinstance(patterns, list) or not patterns:
        raise JobError(f"{name}: bags must be a path, glob or list of them")
    bags: list[str] = []
    for pattern in patterns:
        # normpath: the same path strings `berth replay` run from the same folder reports.
        full = os.path.normpath(base_dir / str(pattern))
        found = sorted(glob.glob(full)) if glob.has_magic(full) else [full]
        if not found or not all(Path(p).exists() for p in found):
            raise JobError(f"{name}: no bag matches {pattern}")
        bags.extend(str(Path(p)) for p in found)
    settings = data.get("settings", [{"estimator": "fg"}])
    if not isinstance(settings, list) or not settings or not all(
            isinstance(s, Mapping) for s in settings):
        raise JobError(f"{name}: settings must be a non-empty list of mappings")
    files = {key: os.path.normpath(base_dir / str(data[key])) for key in ("world", "camera", "boat")
             if key in data}
    items: list[dict[str, Any]] = []
    for bag in bags:
        for setting in settings:
            _check_keys(setting, REPLAY_SETTINGS, f"{name}: setting")
            if setting.get("estimator", "fg") not in ESTIMATORS[1:]:
                raise JobError(f"{name}: setting estimator must be one of fg, ekf, pnp")
            label = ",".join(f"{k}={setting[k]}" for k in sorted(setting))
            items.append({"key": f"replay/{bag}/{label}", "kind": "replay", "bag": bag,
                          "settings": dict(setting), **files})
    return items
