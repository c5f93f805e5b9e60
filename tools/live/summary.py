"""The `berth live --json` object and the run's output files."""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from tools.procstat import peak_rss_mb

if TYPE_CHECKING:
    from tools.live.runner import LiveRunner

__all__ = ["Ring", "open_estimate_stream", "stats", "summarize", "write_outputs"]


class Ring:
    """The newest `size` floats in a buffer allocated (and touched) once: flat RSS.

    A deque of Python floats costs ~32 B a sample and grows until its maxlen; this
    costs 8 B a sample, all of it at the start.
    """

    def __init__(self, size: int) -> None:
        self._values = np.full(size, np.nan)
        self._count = 0

    def append(self, value: float) -> None:
        """Add a value, overwriting the oldest once full."""
        self._values[self._count % self._values.size] = value
        self._count += 1

    def __len__(self) -> int:
        return min(self._count, self._values.size)

    def __iter__(self) -> Iterator[float]:
        n = self._values.size
        start = self._count % n if self._count > n else 0
        return iter(np.roll(self._values, -start)[:len(self)].tolist())


def stats(values: Iterable[float]) -> dict[str, float]:
    """Return median, p99 and max (NaN when empty)."""
    arr = np.fromiter(values, dtype=float)
    if arr.size == 0:
        return {"median": math.nan, "p99": math.nan, "max": math.nan}
    return {"median": float(np.median(arr)), "p99": float(np.percentile(arr, 99)),
            "max": float(np.max(arr))}


def summarize(runner: LiveRunner, start: int) -> dict[str, Any]:
    """Return the --json object of a finished run (and write DIR's files with --out).

    The final errors are of berth's own estimate against the docked pose (0, 0, pi):
    on the boat there is no other truth (vehicle-sim's --truth has the simulator's).
    """
    from control.simulate import is_docked
    from tags.frames import pose3_to_pose2d, wrap_angle

    final = runner.latest
    result: dict[str, Any] = {"docked": False, "final_position_error_m": None,
                              "final_heading_error_deg": None}
    if final is not None:
        x, y, heading = pose3_to_pose2d(final.T_map_base)
        speed = float(np.linalg.norm(np.asarray(final.velocity_map_mps)[:2]))
        result.update(
            docked=bool(is_docked(x, y, heading, speed)),
            final_position_error_m=math.hypot(x, y),
            final_heading_error_deg=math.degrees(abs(float(wrap_angle(heading - math.pi)))),
            final_pose_estimate=[x, y, heading])
    clock = runner.link.clock_map
    duration_s = (time.monotonic_ns() - start) * 1e-9
    result.update({
        "mode": runner.config.mode.value, "thrust": runner.config.thrust.value,
        "duration_s": duration_s,
        "latency_ms": stats(runner.latency_ms),
        "cpu_ms_per_frame": stats(runner.cpu_ms),
        "latency_stages_ms": {name: stats(values) for name, values in runner.stages_ms.items()},
        "peak_rss_mb": peak_rss_mb(),
        "faults": runner.faults,
        "watchdog_trips": [{"t_s": (t - start) * 1e-9, "inputs": list(inputs), **details}
                           for (t, inputs), details in zip(runner.watchdog.trips,
                                                           runner.watchdog.trip_details,
                                                           strict=True)],
        "watchdog_jitter_ms": runner.watchdog.jitter_ms(),
        "timeline": list(runner.timeline),
        "clock": {"offset_ms": clock.offset_ns * 1e-6, "drift_ppm": clock.drift_ppm,
                  "timesync_rtt_ms": stats([r * 1e-6 for r in clock.round_trip_ns])},
        "odometry_hz": runner.counts["odometry_sent"] / max(duration_s, 1e-9),
        "vehicle": {"mode": runner.link.status.mode, "armed": runner.link.status.armed,
                    "battery_v": runner.link.status.battery_v,
                    "ekf_flags": runner.link.status.ekf_flags},
        "parameters": runner.param_report,
        "counts": {**runner.counts, **dict(runner.pipeline.counts),
                   "unsigned_refused": runner.link.unsigned_refused,
                   "reset_counter": runner.reset_counter},
    })
    if runner.recorder is not None:
        result["recording"] = {"dir": str(runner.recorder.dir),
                               "segments": len(runner.recorder.segments),
                               "deleted": runner.recorder.deleted,
                               "dropped": runner.recorder.dropped,
                               "error": runner.recorder.error}
        write_outputs(runner, result)
    return result


def open_estimate_stream(out_dir: Path | None) -> TextIO | None:
    """Open DIR/estimate.tum for the online estimates (None without --out).

    Line-buffered, as `berth replay` streams its own: a runner killed with SIGKILL (or a
    Jetson losing power) leaves a file `read_tum` parses, every row but the last.
    """
    if out_dir is None:
        return None
    out_dir.mkdir(parents=True, exist_ok=True)
    stream = open(out_dir / "estimate.tum", "w", encoding="utf-8", buffering=1)  # noqa: SIM115
    stream.write("# berth live: online estimates of base_link in map (t x y z qx qy qz qw)\n")
    return stream


def write_outputs(runner: LiveRunner, result: dict[str, Any]) -> None:
    """Close DIR/estimate.tum (streamed as the run went); write DIR/live.json."""
    import json

    from tags.yamlio import atomic_write_text

    if runner.config.out_dir is None:
        return
    if runner.estimate_tum is not None:
        runner.estimate_tum.close()  # usually closed at shutdown already
    atomic_write_text(runner.config.out_dir / "live.json", json.dumps(result, default=str))
