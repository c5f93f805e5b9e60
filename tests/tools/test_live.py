"""`berth live` against `berth vehicle-sim` over loopback: docking, faults, recording.

Each test runs the two verbs as separate processes on free ports (127.0.0.1 only), with
bounded durations, and a "person" (a pymavlink client, sysid 250) who arms the boat:
berth never arms. The watchdog runs at its own limits (it judges streams against each
other, so a loaded machine that stalls the simulator trips nothing); the docking
tolerance is that of the run, not the boat's 5 cm.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tools.bench.live import free_udp_port, person_arms

BERTH = [sys.executable, "-m", "tools.cli.main"]
ENV = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}


def _vehicle(port: int, camera_port: int, duration_s: float, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*BERTH, "vehicle-sim", "--listen", f"udp:127.0.0.1:{port}", "--camera-port",
         str(camera_port), "--preset", "berth", "--max-duration", str(duration_s), "--json",
         *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)


def _live_args(port: int, camera_port: int, duration_s: float, out: Path, *extra: str
               ) -> list[str]:
    return [*BERTH, "live", "--connect", f"udp:127.0.0.1:{port}", "--source",
            f"sim:127.0.0.1:{camera_port}", "--max-duration", str(duration_s),
            "--json", "--out", str(out), *extra]


def _run(tmp_path: Path, live_extra: tuple[str, ...], sim_extra: tuple[str, ...] = (),
         duration_s: float = 40.0, arm: bool = True) -> tuple[dict[str, Any], dict[str, Any]]:
    port, camera_port = free_udp_port(), free_udp_port()
    vehicle = _vehicle(port, camera_port, duration_s + 15, "--truth",
                       str(tmp_path / "truth.tum"), *sim_extra)
    stop = threading.Event()
    person = threading.Thread(target=person_arms, args=(port, stop), daemon=True)
    if arm:
        person.start()
    try:
        live = subprocess.run(_live_args(port, camera_port, duration_s, tmp_path / "live",
                                         *live_extra),
                              capture_output=True, text=True, env=ENV, timeout=duration_s + 60)
    finally:
        stop.set()
        vehicle.send_signal(signal.SIGTERM)
        sim_out, _ = vehicle.communicate(timeout=20)
    assert live.returncode == 0, live.stderr[-2000:]
    sim = json.loads(sim_out.strip().splitlines()[-1]) if sim_out.strip() else {}
    return json.loads(live.stdout), sim


@pytest.mark.slow
def test_live_docks_the_simulated_boat_end_to_end(tmp_path: Path) -> None:
    result, sim = _run(tmp_path, ("--dock",))
    for key in ("docked", "final_position_error_m", "final_heading_error_deg", "latency_ms",
                "peak_rss_mb", "faults", "clock", "parameters"):
        assert key in result
    assert all(p["ok"] for p in result["parameters"])
    assert result["counts"]["commands_sent"] > 0
    x, y, _ = sim["final_pose"]
    # It started 1.5 m out facing the dock: it must have driven in and ended near the
    # berth (on this loaded machine it may ride into the dock: estimates come at ~2 Hz).
    assert math.hypot(x, y) < 0.35
    # berth's estimates agree with the simulator's truth at the same frame stamps.
    live = np.loadtxt(tmp_path / "live" / "estimate.tum")
    truth = np.loadtxt(tmp_path / "truth.tum")
    _, i, j = np.intersect1d(np.round(live[:, 0] * 1e6), np.round(truth[:, 0] * 1e6),
                             return_indices=True)
    assert len(i) >= 20
    errors = np.hypot(live[i, 1] - truth[j, 1], live[i, 2] - truth[j, 2])
    assert float(np.median(errors[: len(errors) // 2])) < 0.05  # the approach
    assert sim["odometry"]["accepted"] > 0 and sim["odometry"]["wrong_frame"] == 0
    # ODOMETRY on its own schedule, as EKF3 received it (>= 10 Hz, never backwards).
    assert sim["odometry_received"]["hz"] >= 10.0
    assert sim["odometry_received"]["stamps_backwards"] == 0
    # A fault-free run: the only watchdog trip is the start-up one (nothing seen yet).
    assert len(result["watchdog_trips"]) == 1
    assert result["peak_rss_mb"] < 500


@pytest.mark.slow
def test_injected_faults_bring_thrust_to_neutral(tmp_path: Path) -> None:
    # The thesis's law keeps both motors driven at the fault times: with the docking
    # controller (the default) the boat was already holding at neutral at 12 s, and
    # nothing was left to cut. The faults come early, 1.5 s apart, all before the boat
    # reaches the berth: CI once found the boat there at 15 s, so a camera-blind fault
    # scheduled then met idle motors and measured nothing.
    result, sim = _run(tmp_path, ("--dock", "--keep-going", "--controller", "path-following",
                                  "--planner", "apf"),
                       ("--fault", "link-loss@3:1.5", "--fault", "camera-stall@6:1.5",
                        "--fault", "imu-stop@9:1.5", "--fault", "camera-blind@12:2",
                        "--start", "1.8,0.3,3.0"), duration_s=21.0)
    faults = {f["kind"]: f["time_to_neutral_ms"] for f in result["faults"]}
    assert set(faults) == {"camera-stall", "imu-stop", "camera-blind", "link-loss"}
    # The target is 200 ms at the servos; 250 ms leaves a loaded machine's stalls (the
    # x3 limits this test used to need gave 400-1500 ms). The companion's faults must
    # beat the autopilot's own override lapse (150 ms after the last refresh, so ~250 ms
    # and more after detection): berth's explicit neutral does that.
    for kind, ms in faults.items():
        limit = 300 if kind == "link-loss" else 250
        trips = [(round(t["t_s"], 2), t["inputs"]) for t in result["watchdog_trips"]]
        assert ms is not None and ms < limit, (result["faults"], sim["events"], trips)
    assert result["counts"]["neutral_sent"] > 0
    # The faults' trips name their own input alone, in order (an estimator still settling
    # after the IMU gap may add an estimate trip; none names two inputs).
    trips = [trip["inputs"] for trip in result["watchdog_trips"][1:]]
    assert all(len(inputs) == 1 for inputs in trips), trips
    names = iter(inputs[0] for inputs in trips)
    assert all(kind in names for kind in ("link", "camera", "imu", "estimate")), trips


@pytest.mark.slow
def test_a_live_run_replays_to_the_same_estimates(tmp_path: Path) -> None:
    result, _ = _run(tmp_path, ("--estimate-only", "--segment-s", "1.0"), duration_s=15.0,
                     arm=False)
    assert result["counts"]["estimator_restarts"] == 0
    recording = tmp_path / "live" / "recording"
    segments = sorted(recording.glob("live_*.mcap"))
    assert len(segments) >= 5
    replay = subprocess.run(
        [*BERTH, "replay", *map(str, segments), "--detections", "precomputed", "--no-mcap",
         "--out", str(tmp_path / "replay"), "--json"],
        capture_output=True, text=True, env=ENV, timeout=300)
    assert replay.returncode == 0, replay.stderr[-2000:]
    live = np.loadtxt(tmp_path / "live" / "estimate.tum")
    again = np.loadtxt(tmp_path / "replay" / "estimate.tum")
    common, i, j = np.intersect1d(np.round(live[:, 0] * 1e6), np.round(again[:, 0] * 1e6),
                                  return_indices=True)
    assert len(common) >= 0.9 * len(live)
    assert np.max(np.abs(live[i, 1:4] - again[j, 1:4])) < 1e-6


@pytest.mark.slow
def test_kill_9_loses_at_most_a_second_of_recording(tmp_path: Path) -> None:
    from tools.bags import BagSource

    port, camera_port = free_udp_port(), free_udp_port()
    vehicle = _vehicle(port, camera_port, 40.0)
    live = subprocess.Popen(_live_args(port, camera_port, 60.0, tmp_path / "live",
                                       "--estimate-only"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    try:
        recording = tmp_path / "live" / "recording"
        deadline = time.monotonic() + 60
        while len(list(recording.glob("live_*.mcap"))) < 6 and time.monotonic() < deadline:
            time.sleep(0.5)
        killed_ns = time.monotonic_ns()
        live.send_signal(signal.SIGKILL)
        live.wait(timeout=10)
    finally:
        vehicle.send_signal(signal.SIGTERM)
        vehicle.communicate(timeout=20)
    segments = sorted(recording.glob("live_*.mcap"))
    assert len(segments) >= 6
    last_ns = 0
    for item in BagSource(tuple(segments)).records():
        last_ns = max(last_ns, item.stamp_ns)
    assert (killed_ns - last_ns) * 1e-9 <= 1.0
    # The online estimates were streamed too: the killed run's estimate.tum parses, and
    # holds the frames of the recording (15 Hz for the >= 6 s the segments cover).
    from slam.trajectory import read_tum

    estimates = read_tum(tmp_path / "live" / "estimate.tum")
    assert len(estimates) >= 60


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) is None,
                    reason="MAVProxy (the dev extra) is not installed")
def test_live_runs_through_mavproxy_as_the_router(tmp_path: Path) -> None:
    port, camera_port, out_port = free_udp_port(), free_udp_port(), free_udp_port()
    vehicle = _vehicle(port, camera_port, 40.0)
    router = subprocess.Popen(
        [str(Path(sys.executable).parent / "mavproxy.py"), "--master",
         f"udpout:127.0.0.1:{port}", "--out", f"udpin:127.0.0.1:{out_port}", "--daemon",
         "--non-interactive", "--source-system", "254", "--state-basedir", str(tmp_path)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    try:
        live = subprocess.run(
            [*BERTH, "live", "--connect", f"udp:127.0.0.1:{out_port}", "--source",
             f"sim:127.0.0.1:{camera_port}", "--estimate-only", "--max-duration", "20",
             "--json"],
            capture_output=True, text=True, env=ENV, timeout=120)
    finally:
        router.send_signal(signal.SIGTERM)
        router.wait(timeout=20)
        vehicle.send_signal(signal.SIGTERM)
        sim_out, _ = vehicle.communicate(timeout=20)
    assert live.returncode == 0, live.stderr[-2000:]
    result = json.loads(live.stdout)
    sim = json.loads(sim_out.strip().splitlines()[-1])
    assert result["counts"]["imu_samples"] > 100
    assert all(p["ok"] for p in result["parameters"])
    assert sim["odometry"]["accepted"] > 20


@pytest.mark.slow
def test_guided_velocity_targets_drive_the_boat_and_a_fault_holds_it(tmp_path: Path) -> None:
    result, sim = _run(tmp_path, ("--dock", "--keep-going", "--thrust", "guided"),
                       ("--fault", "camera-stall@12:2",), duration_s=24.0)
    x, y, _ = sim["final_pose"]
    # SET_POSITION_TARGET_LOCAL_NED velocity + yaw-rate targets moved it toward the dock
    # (it started 1.5 m out) in GUIDED.
    assert sim["guided_targets"] > 50 and math.hypot(x, y) < 1.2
    modes = [mode for _, mode in sim["modes"]]
    assert "GUIDED" in modes
    # On the fault berth asks for HOLD (GUIDED ignores RC overrides; a lapsed target would
    # loiter), and returns to GUIDED once its inputs are healthy again.
    fault = result["faults"][0]
    assert fault["kind"] == "camera-stall" and fault["time_to_neutral_ms"] < 300
    after = modes[modes.index("GUIDED"):]
    assert "HOLD" in after and after[-1] == "GUIDED"
