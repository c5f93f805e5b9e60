"""The autopilot's handlers of what the companion sends (ArduRover's GCS_MAVLink side).

One method per message, `_on_<message name>`, dispatched by `VehicleSim._receive`:
heartbeats, RC_CHANNELS_OVERRIDE only from SYSID_MYGCS, COMMAND_LONG (arm, mode, message
intervals), GUIDED velocity targets, ODOMETRY with EKF3's frame and jump checks,
TIMESYNC, parameters and MAVLink2 signing. They only update the vehicle's state; the
loop in `tools.vehicle.autopilot` turns it into motion and streams.
"""

from __future__ import annotations

import math
from typing import Any

from control.mavlink import ROVER_MODES
from tools.vehicle.config import VehicleSimConfig

__all__ = ["GcsHandlers"]


class GcsHandlers:
    """The message handlers of `tools.vehicle.autopilot.VehicleSim` (a mixin of its state)."""

    config: VehicleSimConfig
    params: dict[str, float]
    mavlink: Any
    mav: Any
    conn: Any
    unsigned_refused: int
    mode: str
    armed: bool
    armed_at: float | None
    control_at: float | None
    overrides: dict[int, tuple[int, float]]
    held_pwm: dict[int, int]
    override_rx: list[float]
    odometry_rx: list[tuple[float, int]]
    guided_targets: int
    modes: list[tuple[float, str]]
    guided: tuple[float, float, float] | None
    loiter_xy: tuple[float, float] | None
    gcs_last: float | None
    origin_set: bool
    intervals: dict[int, float]
    odometry: dict[str, int]
    odom_last: tuple[float, float, int, float] | None

    def now(self) -> float:
        """Seconds since boot (wall)."""
        raise NotImplementedError

    def boot_us(self) -> int:
        """The autopilot's boot clock, us."""
        raise NotImplementedError

    def _text(self, severity: int, text: str) -> None:
        raise NotImplementedError

    def _from_gcs(self, message: Any) -> bool:
        return bool(message.get_srcSystem() == int(self.params["SYSID_MYGCS"]))

    def _on_heartbeat(self, message: Any) -> None:
        if self._from_gcs(message):
            self.gcs_last = self.now()

    def _on_rc_channels_override(self, message: Any) -> None:
        if not self._from_gcs(message):
            return  # GCS_Common.cpp: only accept control from our gcs
        self.gcs_last = self.now()
        if self.control_at is None and self.armed:
            self.control_at = self.now()
        self.override_rx.append(self.now())
        if len(self.override_rx) > 100_000:
            del self.override_rx[:50_000]
        for channel in range(1, 9):
            value = int(getattr(message, f"chan{channel}_raw"))
            if value == 65535:
                continue
            if value == 0:
                self.overrides.pop(channel, None)
            else:
                self.overrides[channel] = (value, self.now())
                self.held_pwm.pop(channel, None)

    def _on_command_long(self, message: Any) -> None:
        cmd, result = int(message.command), self.mavlink.MAV_RESULT_ACCEPTED
        if cmd == self.mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = message.param1 > 0.5
            self.armed_at = self.now() if self.armed else None
            self._text(6, "Arming motors" if self.armed else "Disarming motors")
        elif cmd == self.mavlink.MAV_CMD_DO_SET_MODE:
            result = self._set_mode(int(message.param2))
        elif cmd == self.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            interval_us = float(message.param2)
            self.intervals[int(message.param1)] = interval_us
        else:
            result = self.mavlink.MAV_RESULT_UNSUPPORTED
        self.mav.command_ack_send(cmd, result)

    def _on_set_mode(self, message: Any) -> None:
        self._set_mode(int(message.custom_mode))

    def _set_mode(self, number: int) -> int:
        names = {v: k for k, v in ROVER_MODES.items()}
        if number not in names:
            return int(self.mavlink.MAV_RESULT_DENIED)
        if names[number] == "GUIDED" and not self.origin_set:
            self._text(4, "Mode change to GUIDED failed: requires position")
            return int(self.mavlink.MAV_RESULT_FAILED)
        if names[number] != self.mode:
            self.modes.append((round(self.now(), 3), names[number]))
        self.mode = names[number]
        self.guided = None
        self.loiter_xy = None
        return int(self.mavlink.MAV_RESULT_ACCEPTED)

    def _on_set_position_target_local_ned(self, message: Any) -> None:
        mask = int(message.type_mask)
        if self.mode != "GUIDED" or message.coordinate_frame not in (1, 7, 8, 9):
            return
        if mask & 0b111000000 != 0b111000000:
            return  # ArduRover ignores targets without ACC_IGNORE
        if mask not in (3559, 1511):
            return  # position targets are not modelled
        rate = 0.0 if mask == 3559 else -float(message.yaw_rate)
        self.guided = (float(message.vx), rate, self.now())
        self.guided_targets += 1
        if self.control_at is None and self.armed:
            self.control_at = self.now()
        self.loiter_xy = None

    def _on_set_gps_global_origin(self, message: Any) -> None:
        del message
        self.origin_set = True

    def _on_odometry(self, message: Any) -> None:
        if message.frame_id != 20 or message.child_frame_id != 12:
            self.odometry["wrong_frame"] += 1  # handle_odometry: only support local FRD
            return
        if message.quality < self.params["VISO_QUAL_MIN"] or message.quality < 0:
            self.odometry["low_quality"] += 1
            return
        x, y, reset = float(message.x), float(message.y), int(message.reset_counter)
        if self.odom_last is not None:
            lx, ly, lreset, lt = self.odom_last
            # EKF3's innovation gate: a jump without a new reset_counter is refused.
            if reset == lreset and math.hypot(x - lx, y - ly) > 0.5 + 1.0 * (self.now() - lt):
                self.odometry["rejected_jump"] += 1
                return
        self.odom_last = (x, y, reset, self.now())
        self.odometry["accepted"] += 1
        self.odometry_rx.append((self.now(), int(message.time_usec)))
        if len(self.odometry_rx) > 100_000:
            del self.odometry_rx[:50_000]

    def _on_timesync(self, message: Any) -> None:
        if message.tc1 == 0:
            self.mav.timesync_send(self.boot_us() * 1000, message.ts1)

    def _on_param_request_read(self, message: Any) -> None:
        name = message.param_id if isinstance(message.param_id, str) else message.param_id.decode()
        if name in self.params:
            self._param_value(name)

    def _on_param_request_list(self, message: Any) -> None:
        del message
        for name in self.params:
            self._param_value(name)

    def _on_param_set(self, message: Any) -> None:
        name = str(message.param_id)
        if name in self.params:
            self.params[name] = float(message.param_value)
            self._param_value(name)

    def _param_value(self, name: str) -> None:
        names = list(self.params)
        self.mav.param_value_send(name.encode(), float(self.params[name]),
                                  self.mavlink.MAV_PARAM_TYPE_REAL32, len(names),
                                  names.index(name))

    def _on_setup_signing(self, message: Any) -> None:
        if self.armed:
            self._text(4, "SETUP_SIGNING refused while armed")
            return
        self._set_key(bytes(message.secret_key))

    def _set_key(self, key: bytes) -> None:
        def allow(_mav: Any, msg_id: int) -> bool:
            ok = self.config.allow_unsigned or msg_id == self.mavlink.MAVLINK_MSG_ID_RADIO_STATUS
            if not ok:
                self.unsigned_refused += 1
            return ok

        self.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=allow)
