"""Live-runner budgets: `berth live` against `berth vehicle-sim` over loopback.

Two runs on free 127.0.0.1 ports, each a pair of processes and a "person" who arms the
boat, with the watchdog at its own limits (scale 1): a docking run (frame-to-command
latency, CPU per frame, peak RSS, TIMESYNC round trip, docking result from the
simulator's truth; ODOMETRY rate and RC-override refresh gaps as the vehicle received
them; watchdog trips, which on a fault-free run are false trips, and the arrival jitter
the watchdog judged) and a fault run (camera stall, IMU stop, estimator loss (tags
occluded), link loss; time to neutral thrust measured at the simulated servo outputs).
The fault run drives the motors with the thesis's path-following law so each fault finds
them running (the docking controller may already hold at neutral). Benchmark seeds
(>= 1000) only.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["free_udp_port", "main", "pair", "person_arms", "render", "run"]

SEED = 1000


def free_udp_port() -> int:
    """Return a UDP port on 127.0.0.1 that nothing is bound to now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def person_arms(port: int, stop: threading.Event) -> None:
    """Arm the boat once its heartbeat is seen, as a person at a GCS would (berth never arms)."""
    from control.mavlink import mavutil

    conn = mavutil().mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250,
                                        source_component=190)
    while not stop.is_set():
        conn.mav.heartbeat_send(6, 8, 0, 0, 4)
        message = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if message is not None and message.get_srcSystem() == 1:
            if message.base_mode & 128:
                break
            conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    conn.close()


def pair(duration_s: float, live_extra: Sequence[str], sim_extra: Sequence[str],
         watchdog_scale: float = 1.0, on_start: Any = None
         ) -> tuple[dict[str, Any], dict[str, Any], list[str]]:
    """Run vehicle-sim and live once; return (live JSON, vehicle JSON, the two commands).

    `on_start(live_process)` is called once the live process runs (the soak samples it).
    """
    berth = [sys.executable, "-m", "tools.cli.main"]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    port, camera_port = free_udp_port(), free_udp_port()
    vehicle_cmd = [*berth, "vehicle-sim", "--listen", f"udp:127.0.0.1:{port}",
                   "--camera-port", str(camera_port), "--preset", "berth", "--seed",
                   str(SEED), "--max-duration", str(duration_s + 20), "--json", *sim_extra]
    live_cmd = [*berth, "live", "--connect", f"udp:127.0.0.1:{port}", "--source",
                f"sim:127.0.0.1:{camera_port}", "--max-duration", str(duration_s),
                "--watchdog-scale", str(watchdog_scale), "--json", *live_extra]
    vehicle = subprocess.Popen(vehicle_cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                               text=True, env=env)
    stop = threading.Event()
    threading.Thread(target=person_arms, args=(port, stop), daemon=True).start()
    try:
        process = subprocess.Popen(live_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   text=True, env=env)
        if on_start is not None:
            on_start(process)
        stdout, stderr = process.communicate(timeout=duration_s + 120)
        live = subprocess.CompletedProcess(live_cmd, process.returncode, stdout, stderr)
    finally:
        stop.set()
        vehicle.send_signal(signal.SIGTERM)
        sim_out, _ = vehicle.communicate(timeout=30)
    result = json.loads(live.stdout) if live.returncode == 0 else {"error": live.stderr[-500:]}
    sim = json.loads(sim_out.strip().splitlines()[-1]) if sim_out.strip() else {}
    return result, sim, [" ".join(vehicle_cmd[3:]), " ".join(live_cmd[3:])]


def run(quick: bool = False, watchdog_scale: float = 1.0,
        duration_s: float | None = None) -> dict[str, Any]:
    """Run the docking and the fault run; return the figures (JSON-able).

    Args:
        quick: a 30 s docking run instead of 40 s (`berth bench all` uses 40 s to stay
            within its budget; the issue's 10 min soak is `duration_s=600`).
        watchdog_scale: multiplier of the watchdog's limits.
        duration_s: docking-run length, s (overrides `quick`).
    """
    if duration_s is None:
        duration_s = 30.0 if quick else 40.0
    wall0 = time.perf_counter()
    dock, dock_sim, dock_cmds = pair(duration_s, ["--dock", "--keep-going"], [],
                                     watchdog_scale)
    # Early, before the boat reaches the berth (a fault finding the motors idle says
    # nothing about neutral).
    faults = ["link-loss@3:1.5", "camera-stall@7:1.5", "imu-stop@11:1.5", "camera-blind@15:2"]
    fault, fault_sim, fault_cmds = pair(
        24.0, ["--dock", "--keep-going", "--controller", "path-following", "--planner", "apf"],
        [a for f in faults for a in ("--fault", f)] + ["--start", "1.8,0.3,3.0"],
        watchdog_scale)
    x, y, heading = dock_sim.get("final_pose", [math.nan] * 3)
    return {
        "seed": SEED, "quick": quick, "duration_s": duration_s,
        "watchdog_scale": watchdog_scale, "loadavg": list(os.getloadavg()),
        "wall_s": time.perf_counter() - wall0,
        "dock": {key: dock.get(key) for key in (
            "docked", "final_position_error_m", "final_heading_error_deg", "latency_ms",
            "latency_stages_ms", "cpu_ms_per_frame", "peak_rss_mb", "clock", "odometry_hz",
            "counts",
            "watchdog_trips", "watchdog_jitter_ms", "error")},
        "dock_vehicle": {"odometry_received": dock_sim.get("odometry_received"),
                         "rc_override_received": dock_sim.get("rc_override_received"),
                         "odometry": dock_sim.get("odometry")},
        "dock_truth": {"final_position_error_m": math.hypot(x, y),
                       "final_heading_error_deg": math.degrees(
                           abs(math.remainder(heading - math.pi, 2 * math.pi)))},
        "faults": fault.get("faults"), "fault_watchdog_trips": fault.get("watchdog_trips"),
        "fault_vehicle_events": fault_sim.get("events"),
        "commands": dock_cmds + fault_cmds,
    }


def render(result: dict[str, Any]) -> str:
    """Return the markdown section of the figures."""
    dock = result["dock"]
    latency, cpu = dock.get("latency_ms") or {}, dock.get("cpu_ms_per_frame") or {}
    vehicle = result.get("dock_vehicle") or {}
    odom, rc = vehicle.get("odometry_received") or {}, vehicle.get("rc_override_received") or {}
    # The first trip is start-up (no input seen yet); any later one is false.
    false_trips = max(0, len(dock.get("watchdog_trips") or []) - 1)
    rtt = (dock.get("clock") or {}).get("timesync_rtt_ms") or {}
    lines = [
        "## Live runner against the vehicle simulator",
        "",
        f"`berth bench live{' --quick' if result['quick'] else ''}` (seed {result['seed']}, "
        f"{result['duration_s']:.0f} s docking run, watchdog limits x{result['watchdog_scale']},"
        f" load average {', '.join(f'{v:.1f}' for v in result['loadavg'])}):",
        "",
        "| figure | value |",
        "| --- | --- |",
        f"| frame-to-command latency median / p99 | {latency.get('median', math.nan):.0f} / "
        f"{latency.get('p99', math.nan):.0f} ms |",
        "| latency by stage, median ms | " + ", ".join(
            f"{name} {(values or {}).get('median', math.nan):.1f}"
            for name, values in (dock.get("latency_stages_ms") or {}).items()) + " |",
        f"| CPU per frame median / p99 | {cpu.get('median', math.nan):.1f} / "
        f"{cpu.get('p99', math.nan):.1f} ms |",
        f"| TIMESYNC round trip median / p99 | {rtt.get('median', math.nan):.0f} / "
        f"{rtt.get('p99', math.nan):.0f} ms |",
        f"| peak RSS | {dock.get('peak_rss_mb') or math.nan:.0f} MB |",
        f"| ODOMETRY at the vehicle: rate / gap p99 / gap max | {odom.get('hz', math.nan):.1f}"
        f" Hz / {odom.get('gap_p99_ms', math.nan):.0f} / {odom.get('gap_max_ms', math.nan):.0f}"
        " ms |",
        f"| RC override refresh at the vehicle: gap p99 / lapses | "
        f"{rc.get('gap_p99_ms', math.nan):.0f} ms / {rc.get('lapses', 'n/a')} |",
        f"| watchdog trips in the fault-free run (after start-up) | {false_trips} |",
        f"| final error (simulator truth) | "
        f"{result['dock_truth']['final_position_error_m'] * 100:.1f} cm, "
        f"{result['dock_truth']['final_heading_error_deg']:.1f} deg |",
    ]
    for fault in result.get("faults") or []:
        lines.append(f"| time to neutral: {fault['kind']} | {fault['time_to_neutral_ms']} ms |")
    lines += ["", "Commands:", "", *[f"    berth {c}" for c in result["commands"]]]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Print the section as markdown (or one JSON object with --json)."""
    from tools.bench.registry import standalone_main

    return standalone_main("tools.bench.live", __doc__ or "", run, render, argv)
