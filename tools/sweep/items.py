"""Run one sweep item: the single function both executors call in their workers."""

from __future__ import annotations

import json
import time
from functools import lru_cache
from pathlib import Path
from typing import Any

__all__ = ["run_item"]


def run_item(item: dict[str, Any]) -> dict[str, Any]:
    """Run one item (a docking run or a bag replay) and return its JSON-able metrics.

    Args:
        item: an item of `tools.sweep.job.load_job` (a dict with `key` and `kind`).

    Returns:
        The run's metrics: for docking what `berth dock-mc` writes per run (runs.json),
        for a replay what `berth replay --json` prints.

    Raises:
        Exception: whatever the run raises; the executor retries and then records it.
    """
    kind = item["kind"]
    if kind == "docking":
        return _run_docking(item)
    if kind == "replay":
        return _run_replay(item)
    raise ValueError(f"unknown item kind {kind!r}")


@lru_cache(maxsize=4)
def _world_boat(world_path: str, boat_path: str) -> tuple[Any, Any]:
    from control.boat import load_boat
    from planning.world import load_world

    return load_world(Path(world_path)), load_boat(Path(boat_path))


def _run_docking(item: dict[str, Any]) -> dict[str, Any]:
    # The run of `tools.docking.montecarlo` (dock-mc) for one RunSpec: same LoopConfig
    # fields, same per-run seed, so the metrics equal dock-mc's for that start. Unlike
    # dock-mc, an exception is raised (and retried by the executor), not folded in.
    # `berth tune` items add a controller name and its gains (by name for dock, a tuple
    # for a thesis law); without them this is the dock-mc run.
    from control.controllers import make_docking_controller
    from tools.docking.loop import LoopConfig, run_loop

    world, boat = _world_boat(item["world"], item["boat"])
    x, y, heading = item["start"]
    vx, vy = item["current_mps"]
    config = LoopConfig((float(x), float(y), float(heading)), estimator=item["estimator"],
                        controller=item.get("controller", "dock"),
                        current_mps=(float(vx), float(vy)), duration_s=item["duration_s"],
                        seed=int(item["seed"]))
    controller = None
    if "gains" in item:
        gains = item["gains"]
        controller = make_docking_controller(config.controller, boat,
                                             1.0 / config.control_rate_hz,
                                             gains if isinstance(gains, dict) else tuple(gains),
                                             exact_state=config.estimator == "truth")
    cpu_start = time.process_time()
    result = run_loop(config, world, boat, controller=controller)
    metrics = dict(result.metrics)
    metrics["index"] = item["index"]
    metrics["cpu_s"] = time.process_time() - cpu_start
    return _jsonable(metrics)


def _run_replay(item: dict[str, Any]) -> dict[str, Any]:
    from slam import Mode, Platform, RobustKernel, TagFactorKind
    from tools.replay.run import DetectionSource, ReplayConfig, replay

    settings = item["settings"]

    def optional(key: str) -> Path | None:
        return Path(item[key]) if key in item else None

    config = ReplayConfig(
        bags=(Path(item["bag"]),), out_dir=None, world=optional("world"),
        camera=optional("camera"), boat=optional("boat"),
        estimators=(str(settings.get("estimator", "fg")),),
        mode=Mode(settings.get("mode", "online")),
        tag_factor=TagFactorKind(settings.get("tag_factor", "corners")),
        robust_kernel=RobustKernel(settings.get("kernel", "cauchy")),
        use_imu=bool(settings.get("use_imu", True)),
        platform=Platform(settings["platform"]) if "platform" in settings else None,
        detections=DetectionSource(settings.get("detections", "auto")),
        max_duration_s=settings.get("max_duration_s"),
        corner_offset_px=float(settings.get("corner_offset_px", 0.5)),
        write_mcap=False, progress=False)
    return _jsonable(replay(config).runs[0].metrics)


def _jsonable(metrics: dict[str, Any]) -> dict[str, Any]:
    # What `berth replay --json` does with paths and enums (default=str), so a result read
    # back from results.jsonl equals the one returned.
    loaded: dict[str, Any] = json.loads(json.dumps(metrics, default=str))
    return loaded
