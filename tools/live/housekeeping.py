"""The live runner's periodic link duties: heartbeats, TIMESYNC, streams, mode, parameters."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from tools.live.config import LiveMode, ThrustMode
from tools.live.inputs import IMU_MESSAGES
from tools.live.params import check_parameters

if TYPE_CHECKING:
    from tools.live.runner import LiveRunner

__all__ = ["housekeep"]


def housekeep(runner: LiveRunner, now: int, every: Any) -> None:
    """Do what is due at `now` (I/O thread): `every(name, period_s, now)` says what is.

    Heartbeats at 1 Hz; TIMESYNC at 5 Hz until the clock map has 5 samples, then 1 Hz;
    every 3 s (once the vehicle is heard) the IMU and SERVO_OUTPUT_RAW streams while no
    IMU arrives, the parameter requests and the EKF origin; the MANUAL/GUIDED request; the
    parameter check; and the per-window timeline.
    """
    link = runner.link
    if every("timeline", runner.config.timeline_s, now):
        from tools.live.summary import stats
        from tools.procstat import rss_mb

        runner.timeline.append({
            "t_s": (now - runner.run_start_ns) * 1e-9, "rss_mb": rss_mb(),
            **{name: stats(values) for name, values in runner.window.items()},
            "odometry_sent": runner.counts["odometry_sent"]})
        runner.window = {name: [] for name in runner.window}
    if every("heartbeat", 1.0, now):
        link.send_heartbeat()
    fast = len(link.clock_map.samples) < 5
    if every("timesync", 0.2 if fast else 1.0, now):
        link.timesync_request()
    if link.status.last_heartbeat_ns and every("setup", 3.0, now):
        if now - runner.last_imu_arrival_ns > 1e9:
            link.request_interval(IMU_MESSAGES[runner.config.imu_message],
                                  runner.config.imu_rate_hz)
            # SERVO_OUTPUT_RAW: the servo outputs, and the autopilot time that tells
            # the watchdog an IMU sample is missing.
            link.request_interval(36, 25.0)
        if not runner.param_report:
            for p in check_parameters({}):
                link.request_param(str(p["name"]))
        origin = runner.world.origin
        link.set_gps_origin(origin.latitude_deg, origin.longitude_deg, origin.altitude_m)
    if (runner.config.set_mode and link.status.last_heartbeat_ns
            and runner.config.mode is not LiveMode.ESTIMATE_ONLY and every("mode", 2.0, now)):
        wanted = "GUIDED" if runner.config.thrust is ThrustMode.GUIDED else "MANUAL"
        if link.status.mode == wanted:
            runner.mode_reached = True
        elif not runner.mode_reached and runner.mode_requests < 3:
            # Once at start (and twice more if unanswered); after a failsafe HOLD a
            # person decides, not berth.
            runner.mode_requests += 1
            link.set_mode(wanted)
        elif (runner.berth_hold and runner.allowed and link.status.mode == "HOLD"
              and wanted == "GUIDED"):
            # Inputs are healthy again after a HOLD berth itself asked for.
            runner.berth_hold = False
            link.set_mode(wanted)
    if every("params", 2.0, now) and link.status.params and not runner.param_report:
        names = {str(p["name"]) for p in check_parameters({})}
        if names <= set(link.status.params):
            runner.param_report = check_parameters(link.status.params)
            for record in runner.param_report:
                if not record["ok"]:
                    runner.log(f"parameter {record['name']} is {record['actual']}, "
                               f"berth needs {record['wanted']} (berth live --print-params)")
