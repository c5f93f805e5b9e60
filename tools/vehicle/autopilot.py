"""An ArduRover-like autopilot over real MAVLink, on berth's boat dynamics and motors.

What it reproduces (ArduPilot/ardupilot paths; see control/mavlink.py for the companion
side): HEARTBEAT type 11 SURFACE_BOAT, autopilot 3 (Rover/GCS_Mavlink.cpp); modes MANUAL,
HOLD, GUIDED (+ LOITER as GUIDED's fallback); RC_CHANNELS_OVERRIDE only from SYSID_MYGCS,
held RC_OVERRIDE_TIME (libraries/GCS_MAVLink/GCS_Common.cpp handle_rc_channels_override,
libraries/RC_Channel/RC_Channel.cpp has_override); PILOT_STEER_TYPE 1 two paddles
(Rover/mode.cpp); GUIDED velocity targets with ACC_IGNORE, timing out after 3 s into
loiter (Rover/mode_guided.cpp); ODOMETRY only
in LOCAL_FRD/BODY_FRD, a jump only with reset_counter incremented (GCS_Common.cpp
handle_odometry, libraries/AP_NavEKF3); SET_MESSAGE_INTERVAL streams; TIMESYNC;
SYSTEM_TIME; PARAM_REQUEST_READ/LIST/PARAM_SET; MAVLink2 signing with SETUP_SIGNING
refused while armed. It never arms itself: a person (a COMMAND_LONG from a test) does.

What a lapsed override leaves (RC_Channels::read_input and RC_Channel::update): with an RC
receiver (`rc_receiver`, the default: a person's transmitter, sticks centred) the channel
returns to the receiver's value, i.e. trim. Without one, read_input() finds no new input
and the channel keeps the last override: the motors keep running until a failsafe. The
failsafes follow Rover/failsafe.cpp failsafe_trigger: a condition (GCS: no heartbeat or
override from SYSID_MYGCS for FS_GCS_TIMEOUT, counted only once one was seen,
Rover/Rover.cpp gcs_failsafe_check; radio: no valid RC input for 0.5 s with FS_THR_ENABLE,
Rover/radio.cpp radio_failsafe_check) must persist FS_TIMEOUT before the overrides are
cleared and FS_ACTION (HOLD) is taken, and none is taken in HOLD. The companion cannot
reach a vehicle it has lost, so on a two-way link loss only these autopilot timers bring
thrust to neutral: RC_OVERRIDE_TIME with a receiver; 0.5 s + FS_TIMEOUT (>= 1 s) without.

Faults for the watchdog tests are injected here, in the world, not in the software under
test: `camera-stall`, `camera-blind` (tags occluded: the estimate is lost), `imu-stop`,
`link-loss` (both directions). For each the simulator measures, at its own servo
outputs, the time from the fault's start to neutral thrust and reports it in a
STATUSTEXT `SIM fault KIND time_to_neutral_ms=N` (queued until the link is back).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from control.contact import resolve_wall_contact
from control.dynamics import base_to_cg, cg_to_base, step, thrusts_to_wrench
from control.mavlink import ROVER_MODES, load_signing_key, mavlink_url, mavutil, pwm_to_throttle
from control.motor import MotorSide, battery_voltage_v, throttle_to_thrust_n
from tags.frames import pose2d_to_pose3
from tools.vehicle.camera import CameraChannel
from tools.vehicle.config import (
    ARDUROVER_DEFAULTS,
    FAULT_KINDS,
    SPAN_US,
    STEP_S,
    TRIM_US,
    Fault,
    VehicleSimConfig,
)
from tools.vehicle.faults import FaultTimer
from tools.vehicle.handlers import GcsHandlers
from tools.vehicle.link import LinkGate, rate_summary
from tools.vehicle.plant import G_MPS2, imu_reading_frd, map_velocity_mps

__all__ = ["ARDUROVER_DEFAULTS", "FAULT_KINDS", "Fault", "VehicleSim", "VehicleSimConfig"]


class VehicleSim(GcsHandlers):
    """The simulated vehicle: call `run()`; it stops by itself after max_duration_s."""

    def __init__(self, config: VehicleSimConfig) -> None:
        self.config = config
        self.params = {**ARDUROVER_DEFAULTS, **config.params}
        self.rng = np.random.default_rng(config.seed)
        module = mavutil()
        self.mavlink = module.mavlink
        url = mavlink_url(config.listen, listen=True)
        self.conn = module.mavlink_connection(url, source_system=1, source_component=1)
        self.conn.mav.file = LinkGate(self.conn, self)
        self.mav = self.conn.mav
        self.unsigned_refused = 0
        if config.signing_key is not None:
            self._set_key(load_signing_key(config.signing_key))
        host = url.split(":")[1]
        self.camera = (CameraChannel(host, config.camera_port)
                       if config.fast_camera is not None else None)
        self.boot_ns = time.monotonic_ns()
        self.boot = self.boot_ns * 1e-9
        x, y, heading = config.start_xy_heading
        self.state_cg = base_to_cg(np.array([x, y, heading, 0.0, 0.0, 0.0]), config.boat)
        self.sim_t = 0.0
        self.mode = "MANUAL"
        self.armed = False
        self.armed_at: float | None = None
        self.control_at: float | None = None  # first command while armed: faults count from it
        self.overrides: dict[int, tuple[int, float]] = {}
        self.held_pwm: dict[int, int] = {}  # a lapsed override without a receiver
        self.override_rx: list[float] = []  # arrival times, for the refresh gaps
        self.override_lapses = 0
        self.failsafe_bits: set[str] = set()
        self.failsafe_start: float | None = None
        self.failsafe_triggered: set[str] = set()
        self.odometry_rx: list[tuple[float, int]] = []  # (arrival, time_usec) accepted
        self.guided_targets = 0
        self.modes: list[tuple[float, str]] = []
        self.guided: tuple[float, float, float] | None = None  # (speed, yaw rate, time)
        self.loiter_xy: tuple[float, float] | None = None
        self.gcs_last: float | None = None
        self.origin_set = False
        self.intervals: dict[int, float] = {}
        self.next_due: dict[str, float] = {}
        self.odometry = {"accepted": 0, "wrong_frame": 0, "rejected_jump": 0,
                         "low_quality": 0}
        self.odom_last: tuple[float, float, int, float] | None = None
        self.servo = (TRIM_US, TRIM_US)
        self.servo_neutral_at: float | None = 0.0  # when the outputs last became neutral
        self.wrench = np.zeros(3)
        self.fault_timer = FaultTimer(config.faults)
        self.imu_last: dict[int, tuple[float, np.ndarray]] = {}
        self.pending_text: list[tuple[int, str]] = []
        self.events: list[str] = []
        self.stopped = False
        self.truth_file = (open(config.truth_tum, "w")  # noqa: SIM115 - closed in run()
                           if config.truth_tum is not None else None)

    def stop(self) -> None:
        """Ask `run()` to return at its next tick."""
        self.stopped = True

    # -- time --------------------------------------------------------------------------
    def now(self) -> float:
        """Seconds since boot (wall)."""
        return time.monotonic() - self.boot

    def boot_us(self) -> int:
        """The autopilot's boot clock, us (with the configured drift)."""
        return int(self.now() * (1.0 + self.config.clock_drift_ppm * 1e-6) * 1e6)

    def physics_us(self) -> int:
        """The physics clock as the autopilot's boot clock, us (the IMU stamps' clock)."""
        return int(self.sim_t * (1.0 + self.config.clock_drift_ppm * 1e-6) * 1e6)

    def active_faults(self, kind: str) -> bool:
        """True while a fault of this kind is on."""
        if self.control_at is None:
            return False
        t = self.now() - self.control_at
        return any(f.kind == kind and f.start_s <= t < f.start_s + f.duration_s
                   for f in self.config.faults)

    def link_down(self) -> bool:
        """True while a link-loss fault is on."""
        return self.active_faults("link-loss")

    # -- main loop ---------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Run until max_duration_s; return a summary."""
        try:
            while self.now() < self.config.max_duration_s and not self.stopped:
                self._receive()
                self._physics()
                self._failsafes()
                self._streams()
                self._faults()
                time.sleep(0.002)
        finally:
            if self.truth_file is not None:
                self.truth_file.close()
            self.conn.close()
            if self.camera is not None:
                self.camera.close()
        base = cg_to_base(self.state_cg, self.config.boat)
        return {"final_pose": [float(v) for v in base[:3]], "mode": self.mode,
                "armed": self.armed, "odometry": dict(self.odometry),
                "odometry_received": rate_summary([t for t, _ in self.odometry_rx],
                                                   [u for _, u in self.odometry_rx]),
                "rc_override_received": {**rate_summary(self.override_rx),
                                         "lapses": self.override_lapses},
                "guided_targets": self.guided_targets, "modes": self.modes,
                "unsigned_refused": self.unsigned_refused, "events": self.events}

    def _text(self, severity: int, text: str) -> None:
        self.events.append(f"{self.now():.3f} {text}")
        self.pending_text.append((severity, text))

    # -- receiving ---------------------------------------------------------------------
    def _receive(self) -> None:
        for _ in range(100):
            message = self.conn.recv_msg()
            if message is None:
                return
            if self.link_down() or message.get_type() == "BAD_DATA":
                continue
            handler = getattr(self, "_on_" + message.get_type().lower(), None)
            if handler is not None:
                handler(message)

    # -- the vehicle ---------------------------------------------------------------------
    def _paddles(self) -> tuple[float, float]:
        """Return the (left, right) motor throttles the mode asks for."""
        boat_now = self.now()
        lapse = float(self.params["RC_OVERRIDE_TIME"])
        for channel, (pwm, stamp) in list(self.overrides.items()):
            if lapse >= 0 and boat_now - stamp >= lapse:
                del self.overrides[channel]
                self.override_lapses += 1
                if not self.config.rc_receiver:
                    self.held_pwm[channel] = pwm  # radio_in keeps the last override
                self._text(6, f"RC override on channel {channel} timed out")
        if not self.armed or self.mode == "HOLD":
            return 0.0, 0.0
        if self.mode == "MANUAL":
            steer = self._channel_pwm(int(self.params["RCMAP_ROLL"]))
            throttle = self._channel_pwm(int(self.params["RCMAP_THROTTLE"]))
            s, t = pwm_to_throttle(steer), pwm_to_throttle(throttle)
            if int(self.params["PILOT_STEER_TYPE"]) == 1:
                return s, t  # two paddles: steering input = left, throttle input = right
            return max(-1.0, min(1.0, t + s)), max(-1.0, min(1.0, t - s))
        return self._guided_paddles(boat_now)

    def _channel_pwm(self, channel: int) -> int:
        if channel in self.overrides:
            return self.overrides[channel][0]
        return self.held_pwm.get(channel, TRIM_US)  # the receiver's centred stick

    def _guided_paddles(self, boat_now: float) -> tuple[float, float]:
        base = cg_to_base(self.state_cg, self.config.boat)
        if self.guided is not None and boat_now - self.guided[2] > 3.0:
            self._text(4, "target not received last 3secs, stopping")
            self.guided = None
            self.loiter_xy = (float(base[0]), float(base[1]))
        if self.guided is not None:
            speed, rate, _ = self.guided
            thr = 0.35 * speed / 0.3 + 1.0 * (speed - float(base[3]))
            steer = 0.5 * (rate - float(base[5]))
            return (max(-1.0, min(1.0, thr - steer)), max(-1.0, min(1.0, thr + steer)))
        if self.loiter_xy is None:
            self.loiter_xy = (float(base[0]), float(base[1]))
        dx, dy = self.loiter_xy[0] - float(base[0]), self.loiter_xy[1] - float(base[1])
        if math.hypot(dx, dy) <= float(self.params["LOIT_RADIUS"]):
            return 0.0, 0.0  # a boat loitering inside its radius drifts with thrust off
        bearing = math.atan2(dy, dx) - float(base[2])
        steer = 0.5 * math.atan2(math.sin(bearing), math.cos(bearing))
        return max(-1.0, min(1.0, 0.4 - steer)), max(-1.0, min(1.0, 0.4 + steer))

    def _physics(self) -> None:
        boat = self.config.boat
        left, right = self._paddles()
        self.servo = (int(TRIM_US + SPAN_US * left), int(TRIM_US + SPAN_US * right))
        neutral = all(abs(pwm - TRIM_US) <= 10 for pwm in self.servo) or not self.armed
        if not neutral:
            self.servo_neutral_at = None
        elif self.servo_neutral_at is None:
            self.servo_neutral_at = self.now()
        elapsed = 0.0 if self.armed_at is None else self.now() - self.armed_at
        voltage = battery_voltage_v(boat.motor, elapsed)
        thrust_l = throttle_to_thrust_n(boat.motor, MotorSide.LEFT, left, voltage)
        thrust_r = throttle_to_thrust_n(boat.motor, MotorSide.RIGHT, right, voltage)
        self.wrench = thrusts_to_wrench(thrust_l, thrust_r, boat)
        target = self.now()
        # Catch up in fixed steps (sending the IMU samples of the stall, as an autopilot
        # that never stalls would have); only a stall past 1 s skips ahead.
        self.sim_t = max(self.sim_t, target - 1.0)
        while self.sim_t + STEP_S <= target:
            self.state_cg = step(self.state_cg, self.wrench, boat, STEP_S)
            if self.config.walls is not None:
                self.state_cg, _ = resolve_wall_contact(self.state_cg, boat, self.config.walls)
            self.sim_t += STEP_S
            self._imu_streams()
            self._camera_stream()

    def _imu_streams(self) -> None:
        """Sample the IMU on the physics clock, so its stamps are regular like a real one's
        however late this process runs."""
        if self.link_down() or self.active_faults("imu-stop"):
            return
        for msg_id, interval_us in self.intervals.items():
            if msg_id not in (105, 26, 27) or interval_us <= 0:
                continue
            key = f"imu{msg_id}"
            due = self.next_due.get(key, 0.0)
            if self.sim_t + 1e-9 >= due:
                self.next_due[key] = max(due + interval_us * 1e-6, self.sim_t)
                self._send_imu(msg_id)

    def _failsafes(self) -> None:
        """Rover's failsafe_trigger: a condition held FS_TIMEOUT clears overrides, HOLD."""
        now = self.now()
        bits = set()
        if (self.params["FS_GCS_ENABLE"] > 0 and self.gcs_last is not None
                and now - self.gcs_last >= self.params["FS_GCS_TIMEOUT"]):
            bits.add("GCS")
        last_rc = self.override_rx[-1] if self.override_rx else None
        if (not self.config.rc_receiver and self.params["FS_THR_ENABLE"] > 0
                and last_rc is not None and now - last_rc > 0.5):
            bits.add("Radio")
        if bits and not self.failsafe_bits:
            self.failsafe_start = now
        if self.failsafe_triggered and not bits:
            self._text(6, "Failsafe Cleared")
        self.failsafe_bits = bits
        self.failsafe_triggered &= bits
        if (bits and not self.failsafe_triggered and self.failsafe_start is not None
                and now - self.failsafe_start > self.params["FS_TIMEOUT"]
                and self.mode != "HOLD" and self.armed):
            self.failsafe_triggered = set(bits)
            self.overrides.clear()
            self.held_pwm.clear()
            if int(self.params["FS_ACTION"]) != 0:
                self.modes.append((round(now, 3), "HOLD"))
                self.mode = "HOLD"
            self._text(4, f"{'/'.join(sorted(bits))} Failsafe")

    def _due(self, name: str, rate_hz: float) -> bool:
        if rate_hz <= 0:
            return False
        now = self.now()
        due = self.next_due.get(name, 0.0)
        if now < due:
            return False
        self.next_due[name] = max(due + 1.0 / rate_hz, now)
        return True

    def _streams(self) -> None:
        if self.link_down():
            return
        if self._due("heartbeat", 1.0):
            base_mode = self.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                self.mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            self.mav.heartbeat_send(11, 3, base_mode, ROVER_MODES[self.mode],
                                    self.mavlink.MAV_STATE_ACTIVE)
            elapsed = 0.0 if self.armed_at is None else self.now() - self.armed_at
            volts = battery_voltage_v(self.config.boat.motor, elapsed)
            self.mav.sys_status_send(0, 0, 0, 100, int(volts * 1000), -1, -1, 0, 0, 0, 0, 0, 0)
            ok = self.odom_last is not None and self.now() - self.odom_last[3] < 1.0
            self.mav.ekf_status_report_send(0x1B if ok else 0x01, 0.1, 0.1, 0.1, 0.1, 0.0)
            self.mav.system_time_send(int(time.time() * 1e6), self.physics_us() // 1000)
        while self.pending_text:
            severity, text = self.pending_text.pop(0)
            self.mav.statustext_send(severity, text.encode()[:50])
        if self._due("servo", 20.0):
            left, right = self.servo
            # Stamped on the physics clock the IMU samples carry: outputs and samples of
            # the same instant agree however late this process runs.
            self.mav.servo_output_raw_send(self.physics_us() & 0xFFFFFFFF, 0, left, 0, right,
                                           0, 0, 0, 0, 0)
        if self.camera is not None:
            self.camera.poll_subscribers()

    def _camera_stream(self) -> None:
        """Render frames on the physics clock, interleaved with the IMU samples in stamp
        order (after a stall too, as a camera beside a running autopilot would)."""
        if self.camera is None or self.config.fast_camera is None:
            return
        due = self.next_due.get("camera", 0.0)
        if self.sim_t + 1e-9 < due:
            return
        self.next_due["camera"] = max(due + 1.0 / self.config.camera_rate_hz, self.sim_t)
        if self.active_faults("camera-stall"):
            return
        base = cg_to_base(self.state_cg, self.config.boat)
        T_map_base = pose2d_to_pose3(float(base[0]), float(base[1]), float(base[2]))
        # Exposure time on the physics clock (the IMU's too), as a companion-side
        # monotonic stamp: both processes share the machine's monotonic clock.
        stamp_ns = self.boot_ns + int(self.sim_t * 1e9)
        frame = self.config.fast_camera.frame(stamp_ns, T_map_base,
                                              blind=self.active_faults("camera-blind"))
        if self.truth_file is not None:
            self.truth_file.write(f"{stamp_ns * 1e-9:.9f} {base[0]:.6f} {base[1]:.6f} "
                                  f"0 0 0 {math.sin(base[2] / 2):.9f} "
                                  f"{math.cos(base[2] / 2):.9f}\n")
        self.camera.send(frame)

    def _send_imu(self, msg_id: int) -> None:
        velocity = map_velocity_mps(self.state_cg, self.config.boat)
        last_t, last_v = self.imu_last.get(msg_id, (self.sim_t - STEP_S, velocity))
        accel = (velocity - last_v) / max(self.sim_t - last_t, STEP_S)
        self.imu_last[msg_id] = (self.sim_t, velocity)
        (fx, fy, fz), (gx, gy, gz) = imu_reading_frd(
            self.state_cg, accel, self.config.boat, 1e6 / self.intervals[msg_id], self.rng)
        stamp_us = self.physics_us()
        if msg_id == 105:
            self.mav.highres_imu_send(stamp_us, fx, fy, fz, gx, gy, gz, 0, 0, 0, 0, 0,
                                      0, 25.0, 0x3F)
        else:
            # SCALED_IMU: mG and mrad/s; RAW_IMU on ArduPilot carries the same scaling.
            values = [round(fx / G_MPS2 * 1000), round(fy / G_MPS2 * 1000),
                      round(fz / G_MPS2 * 1000), round(gx * 1000),
                      round(gy * 1000), round(gz * 1000), 0, 0, 0]
            if msg_id == 26:
                self.mav.scaled_imu_send(stamp_us // 1000, *values)
            else:
                self.mav.raw_imu_send(stamp_us, *values)

    def _faults(self) -> None:
        if self.control_at is None:
            return
        for text in self.fault_timer.update(self.now() - self.control_at, self.control_at,
                                            self.servo_neutral_at):
            self._text(4, text)
