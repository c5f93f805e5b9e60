"""Live-runner soak: `berth live --dock --keep-going` against `berth vehicle-sim` for 10 min.

One pair of processes on free 127.0.0.1 ports (benchmark seed 1000). The boat docks in
the first half minute and is then held at the berth by the controller, so the estimator,
ODOMETRY and the command path run for the whole soak. Reported: the live process's RSS
sampled every 5 s from /proc (growth ratio = the last minute's mean over the second
minute's, after warm-up; budget <= 500 MB), and the run's own per-minute timeline
(frame-to-command latency and CPU per frame medians: their drift is the last minute's
over the second minute's), the ODOMETRY rate and RC-override refresh as the vehicle
received them, and the watchdog's trips (false ones on a fault-free run).
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Sequence
from typing import Any

__all__ = ["main", "render", "run"]


def _ratio(late: list[float], early: list[float]) -> float:
    if not late or not early:
        return math.nan
    return (sum(late) / len(late)) / (sum(early) / len(early))


def run(quick: bool = False, duration_s: float | None = None) -> dict[str, Any]:
    """Run the soak and return its figures (JSON-able).

    Args:
        quick: a 150 s soak instead of 600 s (the figures are then not the soak's).
        duration_s: soak length, s (overrides `quick`).
    """
    from tools.bench.live import SEED, pair
    from tools.procstat import rss_mb

    if duration_s is None:
        duration_s = 150.0 if quick else 600.0
    samples: list[tuple[float, float]] = []
    done = threading.Event()

    def sample(process: Any) -> None:
        def loop() -> None:
            start = time.monotonic()
            while not done.is_set() and process.poll() is None:
                value = rss_mb(process.pid)
                if math.isfinite(value):
                    samples.append((time.monotonic() - start, value))
                done.wait(5.0)

        threading.Thread(target=loop, daemon=True).start()

    wall0 = time.perf_counter()
    try:
        live, vehicle, commands = pair(duration_s, ["--dock", "--keep-going"], [],
                                       on_start=sample)
    finally:
        done.set()
    early = [v for t, v in samples if 60.0 <= t < 120.0]
    late = [v for t, v in samples if t >= duration_s - 60.0]
    timeline = live.get("timeline") or []

    def medians(key: str) -> list[float]:
        return [float((w.get(key) or {}).get("median", math.nan)) for w in timeline]

    latency, cpu = medians("latency_ms"), medians("cpu_ms")
    return {
        "seed": SEED, "quick": quick, "duration_s": duration_s,
        "loadavg": list(os.getloadavg()), "wall_s": time.perf_counter() - wall0,
        "rss_mb": {"samples": samples, "peak": max((v for _, v in samples), default=math.nan),
                   "growth_ratio": _ratio(late, early)},
        "peak_rss_mb": live.get("peak_rss_mb"),
        "latency_drift_ratio": (latency[-1] / latency[1] if len(latency) >= 3
                                else math.nan),
        "cpu_drift_ratio": cpu[-1] / cpu[1] if len(cpu) >= 3 else math.nan,
        "timeline": timeline,
        "latency_ms": live.get("latency_ms"), "cpu_ms_per_frame": live.get("cpu_ms_per_frame"),
        "watchdog_trips": live.get("watchdog_trips"), "counts": live.get("counts"),
        "odometry_received": vehicle.get("odometry_received"),
        "rc_override_received": vehicle.get("rc_override_received"),
        "final_pose_truth": vehicle.get("final_pose"),
        "error": live.get("error"), "commands": commands,
    }


def render(result: dict[str, Any]) -> str:
    """Return the markdown section of the soak."""
    rss = result["rss_mb"]
    odom = result.get("odometry_received") or {}
    rc = result.get("rc_override_received") or {}
    lines = [
        "## Live runner soak against the vehicle simulator",
        "",
        f"`python -m tools.bench.live_soak{' --quick' if result['quick'] else ''}` (seed "
        f"{result['seed']}, {result['duration_s']:.0f} s, load average "
        f"{', '.join(f'{v:.1f}' for v in result['loadavg'])}):",
        "",
        "| figure | value |",
        "| --- | --- |",
        f"| RSS peak (sampled) / growth, last minute over second | {rss['peak']:.0f} MB / "
        f"x{rss['growth_ratio']:.3f} |",
        f"| latency median drift, last minute over second | "
        f"x{result['latency_drift_ratio']:.2f} |",
        f"| CPU per frame median drift | x{result['cpu_drift_ratio']:.2f} |",
        f"| ODOMETRY at the vehicle: rate / gap max | {odom.get('hz', math.nan):.1f} Hz / "
        f"{odom.get('gap_max_ms', math.nan):.0f} ms |",
        f"| RC override refresh: gap p99 / lapses | {rc.get('gap_p99_ms', math.nan):.0f} ms /"
        f" {rc.get('lapses', 'n/a')} |",
        f"| watchdog trips after start-up | {max(0, len(result['watchdog_trips'] or []) - 1)} |",
        "",
        "| minute | latency median (ms) | CPU/frame median (ms) | RSS (MB) |",
        "| --- | --- | --- | --- |",
    ]
    for window in result["timeline"]:
        lines.append(f"| {window['t_s'] / 60:.0f} | "
                     f"{(window.get('latency_ms') or {}).get('median', math.nan):.0f} | "
                     f"{(window.get('cpu_ms') or {}).get('median', math.nan):.1f} | "
                     f"{window.get('rss_mb', math.nan):.0f} |")
    lines += ["", "Commands:", "", *[f"    berth {c}" for c in result["commands"]]]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Print the section as markdown (or one JSON object with --json)."""
    from tools.bench.registry import standalone_main

    return standalone_main("tools.bench.live_soak", __doc__ or "", run, render, argv)


if __name__ == "__main__":
    raise SystemExit(main())
