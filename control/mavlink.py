"""The MAVLink vehicle link to an ArduPilot Rover autopilot (the only core module on pymavlink).

What the link relies on, from ArduRover 4.5-4.7 (paths in ArduPilot/ardupilot):
- RC_CHANNELS_OVERRIDE is accepted only from SYSID_MYGCS (default 255;
  libraries/GCS_MAVLink/GCS_Common.cpp handle_rc_channels_override returns early for any
  other sysid), so the companion speaks as system 255. Overrides lapse after
  RC_OVERRIDE_TIME (3 s) and the channel returns to RC input / trim.
- With PILOT_STEER_TYPE = 1 (two paddles, Rover/mode.cpp get_pilot_input) the steering
  input channel is the left paddle and the throttle input channel the right one; the skid
  mixer (SERVO1/SERVO3 functions 73/74) then drives each motor from its paddle.
- GUIDED SET_POSITION_TARGET_LOCAL_NED velocity targets need ACC_IGNORE in the type mask
  (3559 velocity only, 1511 velocity + yaw rate) and time out after 3 s, after which a
  boat *loiters* (Rover/mode_guided.cpp, TurnRateAndSpeed: "target not received last
  3secs" then start_loiter()).
- ODOMETRY is dropped unless frame_id = MAV_FRAME_LOCAL_FRD (20) and child_frame_id =
  MAV_FRAME_BODY_FRD (12) (GCS_Common.cpp handle_odometry); a jump is accepted only with
  reset_counter incremented.
- HEARTBEAT of a boat is type 11 SURFACE_BOAT, autopilot 3 (Rover/GCS_Mavlink.cpp
  frame_type).
pymavlink's `setup_signing` (pymavlink/mavutil.py) provides MAVLink2 signing; timestamps
are 10 us units since 2015-01-01.
"""

from __future__ import annotations

import hashlib
import math
import os
import stat
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from control.clockmap import ClockMap
from control.errors import VehicleLinkError

__all__ = [
    "FRAME_BODY_FRD",
    "FRAME_LOCAL_FRD",
    "MASK_VELOCITY",
    "MASK_VELOCITY_YAW_RATE",
    "ROVER_MODES",
    "ClockMap",
    "VehicleLink",
    "VehicleStatus",
    "load_signing_key",
    "mavlink_url",
    "mavutil",
    "pwm_to_throttle",
    "signing_timestamp_now",
    "throttle_to_pwm",
]

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_TYPE_SURFACE_BOAT = 11
MAV_COMP_ID_ONBOARD_COMPUTER = 191
FRAME_LOCAL_FRD = 20
FRAME_BODY_FRD = 12
FRAME_LOCAL_NED = 1
MASK_VELOCITY = 3559
"""SET_POSITION_TARGET type mask: velocity only (position, accel (ACC_IGNORE), yaw ignored)."""
MASK_VELOCITY_YAW_RATE = 1511
"""SET_POSITION_TARGET type mask: velocity and yaw rate."""
ROVER_MODES = {"MANUAL": 0, "HOLD": 4, "LOITER": 5, "GUIDED": 15}
"""ArduRover custom_mode numbers (Rover/mode.h)."""
UINT16_IGNORE = 65535
SIGNING_EPOCH_S = 1420070400  # 2015-01-01T00:00:00Z


def mavutil() -> Any:
    """Return pymavlink's mavutil with MAVLink2 selected (signing and ODOMETRY need v2)."""
    # pymavlink picks its wire version from this variable when mavutil is first imported.
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil as module

    return module


def mavlink_url(text: str, listen: bool = False) -> str:
    """Turn a MAVProxy-style connection string into pymavlink's.

    `udp:HOST:PORT` connects to an endpoint listening there (listen=False) or listens on it
    (listen=True); `udpin:`/`udpout:`/`tcp:`/`tcpin:` pass through; `serial:/dev/X:BAUD`
    and `/dev/X[:BAUD]` are serial ports.

    Raises:
        VehicleLinkError: for an unknown scheme or a malformed address.
    """
    scheme, sep, rest = text.partition(":")
    if text.startswith("/dev/") or scheme == "serial":
        return rest if scheme == "serial" else text
    if not sep or scheme not in ("udp", "udpin", "udpout", "tcp", "tcpin"):
        raise VehicleLinkError(f"unknown connection {text!r}; use udp:HOST:PORT, "
                               "tcp:HOST:PORT, udpin:/udpout:/tcpin: or serial:/dev/ttyX:BAUD")
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit():
        raise VehicleLinkError(f"connection {text!r} needs HOST:PORT")
    if scheme == "udp":
        scheme = "udpin" if listen else "udpout"
    elif scheme == "tcp" and listen:
        scheme = "tcpin"
    return f"{scheme}:{host}:{port}"


def throttle_to_pwm(throttle: float, trim_us: int = 1500, span_us: int = 400) -> int:
    """Return the PWM (us) of a throttle in [-1, 1] about the trim (clipped)."""
    return round(trim_us + span_us * max(-1.0, min(1.0, throttle)))


def pwm_to_throttle(pwm_us: float, trim_us: int = 1500, span_us: int = 400) -> float:
    """Return the throttle in [-1, 1] of a PWM (us) about the trim (clipped)."""
    return max(-1.0, min(1.0, (pwm_us - trim_us) / span_us))


def load_signing_key(path: str | Path) -> bytes:
    """Read a 32-byte MAVLink2 signing key; refuse a file others can read.

    The file holds 64 hex digits, 32 raw bytes, or a passphrase (hashed with SHA-256 as
    MAVProxy's `signing setup` does). The key is never logged.

    Raises:
        VehicleLinkError: missing file, permissions other than 0600/0400, empty key.
    """
    path = Path(path)
    try:
        mode = path.stat().st_mode
        data = path.read_bytes()
    except OSError as exc:
        raise VehicleLinkError(f"{path}: cannot read signing key ({exc.strerror})") from exc
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise VehicleLinkError(f"{path}: signing key is readable by others "
                               f"(mode {stat.S_IMODE(mode):o}); chmod 600 it")
    if len(data) == 32:
        return data
    text = data.strip()
    if not text:
        raise VehicleLinkError(f"{path}: empty signing key")
    try:
        if len(text) == 64:
            return bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        pass
    return hashlib.sha256(text).digest()


def signing_timestamp_now() -> int:
    """Return the MAVLink2 signing timestamp of now (10 us units since 2015-01-01)."""
    return int((max(time.time(), SIGNING_EPOCH_S) - SIGNING_EPOCH_S) * 1e5)


class SigningTimestampStore:
    """Persist the signing timestamp beside the key so a restart never reuses one."""

    def __init__(self, key_path: Path) -> None:
        self.path = key_path.with_name(key_path.name + ".timestamp")

    def load(self) -> int:
        """Return max(stored + 1 s, now): the stream must move forward across restarts."""
        stored = 0
        try:
            stored = int(self.path.read_text().strip()) + 100_000
        except (OSError, ValueError):
            stored = 0
        return max(stored, signing_timestamp_now())

    def save(self, timestamp: int) -> None:
        """Write the timestamp atomically."""
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(f"{int(timestamp)}\n")
        os.replace(tmp, self.path)


@dataclass
class VehicleStatus:
    """What the companion knows of the vehicle (from its messages).

    Attributes:
        last_heartbeat_ns, last_message_ns: companion times of the newest ones, ns (0: none).
        mode: ArduRover mode name (or the number as text).
        armed: the safety-armed flag of the heartbeat.
        vehicle_type, autopilot: from the heartbeat.
        ekf_flags: EKF_STATUS_REPORT flags.
        battery_v: SYS_STATUS voltage, V.
        servo_us: SERVO_OUTPUT_RAW servo1..8 (us) and its autopilot time (us).
        statustext: recent (companion ns, severity, text), newest last.
        params: PARAM_VALUEs received, by name.
    """

    last_heartbeat_ns: int = 0
    last_message_ns: int = 0
    mode: str = ""
    armed: bool = False
    vehicle_type: int = -1
    autopilot: int = -1
    ekf_flags: int = 0
    battery_v: float = math.nan
    servo_us: tuple[int, ...] = ()
    servo_time_us: int = 0
    statustext: deque[tuple[int, int, str]] = field(default_factory=lambda: deque(maxlen=200))
    params: dict[str, float] = field(default_factory=dict)


_MODE_NAMES = {number: name for name, number in ROVER_MODES.items()}


class VehicleLink:
    """A pymavlink connection to the autopilot, speaking as the GCS system id.

    Args:
        url: MAVProxy-style connection string (see `mavlink_url`).
        source_system: our system id (SYSID_MYGCS: RC overrides are accepted only from it).
        source_component: our component id.
        signing_key: MAVLink2 key path (0600), or None for an unsigned link.
        allow_unsigned: accept unsigned messages from the vehicle when signing.
        clock: companion clock, ns (monotonic by default).
    """

    def __init__(self, url: str, source_system: int = 255,
                 source_component: int = MAV_COMP_ID_ONBOARD_COMPUTER,
                 signing_key: Path | None = None, allow_unsigned: bool = False,
                 clock: Callable[[], int] = time.monotonic_ns) -> None:
        module = mavutil()
        self.mavlink = module.mavlink
        self.clock = clock
        try:
            self.conn = module.mavlink_connection(
                mavlink_url(url), source_system=source_system,
                source_component=source_component, autoreconnect=True, robust_parsing=True)
        except OSError as exc:
            raise VehicleLinkError(f"cannot open {url}: {exc}") from exc
        self.status = VehicleStatus()
        self.clock_map = ClockMap()
        self.target_system = 1
        self.target_component = 1
        self.unsigned_refused = 0
        self._timesync_sent: dict[int, int] = {}
        self._signing_store: SigningTimestampStore | None = None
        self.allow_unsigned = allow_unsigned
        if signing_key is not None:
            self._sign_with(load_signing_key(signing_key), Path(signing_key))
        self.mav = self.conn.mav
        # Two threads send (the live runner's I/O loop and its estimator): one packet at a
        # time, or two could share a sequence number or a signing timestamp (a replay to
        # the autopilot, which drops it).
        self._send_lock = threading.Lock()
        raw_send = self.mav.send

        def locked_send(*args: Any, **kwargs: Any) -> None:
            with self._send_lock:
                raw_send(*args, **kwargs)

        self.mav.send = locked_send

    def _sign_with(self, key: bytes, key_path: Path) -> SigningTimestampStore:
        """Sign this link with `key`; its timestamps persist beside `key_path`."""
        store = SigningTimestampStore(key_path)
        self._signing_store = store

        def _allow(_mav: Any, msg_id: int) -> bool:
            # RADIO_STATUS comes unsigned from radios (ArduPilot accepts it too).
            ok = self.allow_unsigned or msg_id == self.mavlink.MAVLINK_MSG_ID_RADIO_STATUS
            if not ok:
                self.unsigned_refused += 1
            return ok

        self.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=_allow,
                                initial_timestamp=store.load())
        return store

    def provision_signing(self, key_path: Path, timeout_s: float = 5.0) -> dict[str, Any]:
        """Give the (disarmed) vehicle a signing key with SETUP_SIGNING, then sign this link.

        The key comes from a 0600 file (`load_signing_key`) and is never logged. ArduPilot
        refuses SETUP_SIGNING while armed (GCS_Signing.cpp handle_setup_signing), so berth
        does not send it then. Success is a signed HEARTBEAT from the vehicle after the
        switch (unsigned traffic is refused from then on, unless `allow_unsigned`).

        Args:
            key_path: the key file; its timestamp file goes beside it.
            timeout_s: how long to wait for the vehicle's heartbeat and its signed reply, s.

        Returns:
            What happened: the vehicle's system id, the initial timestamp sent, the
            unsigned messages refused while waiting.

        Raises:
            VehicleLinkError: an unreadable key, no heartbeat, an armed vehicle, or no
                signed heartbeat after the key was sent.
        """
        key = load_signing_key(key_path)
        deadline = time.monotonic() + timeout_s
        since_ns = self.clock()  # the armed state of a fresh heartbeat, not a remembered one
        while self.status.last_heartbeat_ns <= since_ns and time.monotonic() < deadline:
            self.send_heartbeat()
            self.poll()
            time.sleep(0.05)
        if self.status.last_heartbeat_ns <= since_ns:
            raise VehicleLinkError(f"no vehicle heartbeat within {timeout_s:g} s")
        if self.status.armed:
            raise VehicleLinkError("the vehicle is armed: ArduPilot refuses SETUP_SIGNING "
                                   "while armed; disarm it first")
        timestamp = SigningTimestampStore(Path(key_path)).load()
        for _ in range(3):  # over UDP a datagram can be lost; the vehicle takes repeats
            self.mav.setup_signing_send(self.target_system, self.target_component,
                                        list(key), timestamp)
            time.sleep(0.05)
        store = self._sign_with(key, Path(key_path))
        heard_at = self.status.last_heartbeat_ns
        while time.monotonic() < deadline:
            self.send_heartbeat()
            for _, message in self.poll():
                if message.get_type() == "HEARTBEAT" and message.get_signed() \
                        and message.get_srcSystem() == self.target_system:
                    store.save(int(self.mav.signing.timestamp))
                    return {"provisioned": True, "vehicle_system": self.target_system,
                            "initial_timestamp": timestamp,
                            "unsigned_refused": self.unsigned_refused}
            time.sleep(0.05)
        raise VehicleLinkError("the vehicle sent no signed heartbeat after SETUP_SIGNING "
                               f"(last unsigned one {heard_at} ns); is signing supported?")

    # -- sending -------------------------------------------------------------------------
    def send_heartbeat(self) -> None:
        """Send the companion's HEARTBEAT (onboard controller, no autopilot)."""
        self.mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0,
                                self.mavlink.MAV_STATE_ACTIVE)

    def request_interval(self, message_id: int, rate_hz: float) -> None:
        """Ask for a message at a rate with MAV_CMD_SET_MESSAGE_INTERVAL (0 Hz stops it)."""
        interval_us = -1 if rate_hz <= 0 else int(1e6 / rate_hz)
        self.mav.command_long_send(self.target_system, self.target_component,
                                   self.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                   message_id, interval_us, 0, 0, 0, 0, 0)

    def set_mode(self, name: str) -> None:
        """Ask for an ArduRover mode by name (MANUAL, HOLD, GUIDED)."""
        self.mav.command_long_send(self.target_system, self.target_component,
                                   self.mavlink.MAV_CMD_DO_SET_MODE, 0,
                                   self.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                   ROVER_MODES[name], 0, 0, 0, 0, 0)

    def rc_override(self, channels_us: dict[int, int]) -> None:
        """Override RC channels 1..8 (us; 0 releases a channel; others left alone)."""
        values = [UINT16_IGNORE] * 8
        for channel, pwm in channels_us.items():
            if not 1 <= channel <= 8:
                raise VehicleLinkError(f"RC channel {channel} out of 1..8")
            values[channel - 1] = int(pwm)
        self.mav.rc_channels_override_send(self.target_system, self.target_component, *values)

    def velocity_target(self, forward_mps: float, yaw_rate_radps: float | None,
                        companion_ns: int) -> None:
        """Send a GUIDED body-frame velocity (and yaw-rate) target.

        Args:
            forward_mps: forward speed, m/s.
            yaw_rate_radps: yaw rate, CCW positive (FLU), rad/s; None for velocity only.
            companion_ns: companion time of the command, ns.
        """
        mask = MASK_VELOCITY if yaw_rate_radps is None else MASK_VELOCITY_YAW_RATE
        # MAV_FRAME_BODY_NED (8): x forward, yaw rate clockwise positive (NED).
        rate = 0.0 if yaw_rate_radps is None else -yaw_rate_radps
        self.mav.set_position_target_local_ned_send(
            self._boot_ms(companion_ns), self.target_system, self.target_component, 8, mask,
            0, 0, 0, forward_mps, 0, 0, 0, 0, 0, 0, rate)

    def odometry(self, companion_ns: int, position_frd_m: Sequence[float],
                 quat_frd_wxyz: Sequence[float], velocity_body_frd_mps: Sequence[float],
                 rates_frd_radps: Sequence[float], pose_covariance21: Sequence[float],
                 velocity_covariance21: Sequence[float], reset_counter: int,
                 quality_pct: int) -> None:
        """Send ODOMETRY in the frames EKF3 accepts (LOCAL_FRD pose, BODY_FRD velocity)."""
        self.mav.odometry_send(
            self._autopilot_us(companion_ns), FRAME_LOCAL_FRD, FRAME_BODY_FRD,
            *[float(v) for v in position_frd_m], [float(v) for v in quat_frd_wxyz],
            *[float(v) for v in velocity_body_frd_mps], *[float(v) for v in rates_frd_radps],
            [float(v) for v in pose_covariance21], [float(v) for v in velocity_covariance21],
            int(reset_counter) % 256, self.mavlink.MAV_ESTIMATOR_TYPE_VISION, int(quality_pct))

    def set_gps_origin(self, latitude_deg: float, longitude_deg: float,
                       altitude_m: float) -> None:
        """Set the EKF origin (no GPS on a pool boat; GUIDED needs an origin)."""
        self.mav.set_gps_global_origin_send(self.target_system, int(latitude_deg * 1e7),
                                            int(longitude_deg * 1e7), int(altitude_m * 1e3),
                                            self._autopilot_us(self.clock()))

    def timesync_request(self) -> None:
        """Send a TIMESYNC request (tc1 = 0); the reply feeds the clock map."""
        now = self.clock()
        self._timesync_sent[now] = now
        if len(self._timesync_sent) > 32:
            self._timesync_sent.pop(next(iter(self._timesync_sent)))
        self.mav.timesync_send(0, now)

    def request_param(self, name: str) -> None:
        """Ask for one parameter's PARAM_VALUE."""
        self.mav.param_request_read_send(self.target_system, self.target_component,
                                         name.encode("ascii"), -1)

    def close(self) -> None:
        """Persist the signing timestamp and close the connection."""
        if self._signing_store is not None:
            self._signing_store.save(int(self.mav.signing.timestamp))
        self.conn.close()

    # -- receiving -----------------------------------------------------------------------
    def poll(self, limit: int = 200) -> list[tuple[int, Any]]:
        """Read what has arrived (non-blocking); update the status; return (ns, message)."""
        received: list[tuple[int, Any]] = []
        for _ in range(limit):
            try:
                message = self.conn.recv_msg()
            except (OSError, ConnectionError):
                break
            if message is None:
                break
            now = self.clock()
            kind = message.get_type()
            if kind == "BAD_DATA":
                continue
            self._update(now, kind, message)
            received.append((now, message))
        return received

    def _update(self, now: int, kind: str, message: Any) -> None:
        status = self.status
        if message.get_srcSystem() == self.target_system:
            status.last_message_ns = now
        if kind == "HEARTBEAT" and message.type != MAV_TYPE_ONBOARD_CONTROLLER \
                and message.autopilot != MAV_AUTOPILOT_INVALID:
            status.last_heartbeat_ns = now
            status.vehicle_type = message.type
            status.autopilot = message.autopilot
            status.mode = _MODE_NAMES.get(message.custom_mode, str(message.custom_mode))
            status.armed = bool(message.base_mode & self.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            self.target_system = message.get_srcSystem()
        elif kind == "TIMESYNC" and message.tc1 != 0 and message.ts1 in self._timesync_sent:
            sent = self._timesync_sent.pop(message.ts1)
            rtt = now - sent
            self.clock_map.round_trip_ns.append(rtt)
            self.clock_map.add((sent + now) // 2, int(message.tc1), rtt)
        elif kind == "SYSTEM_TIME" and len(self.clock_map.round_trip_ns) == 0:
            # Without TIMESYNC replies, SYSTEM_TIME's boot time at arrival is the fallback.
            self.clock_map.add(now, int(message.time_boot_ms) * 1_000_000, 10**9)
        elif kind == "EKF_STATUS_REPORT":
            status.ekf_flags = int(message.flags)
        elif kind == "SYS_STATUS":
            status.battery_v = message.voltage_battery / 1000.0
        elif kind == "SERVO_OUTPUT_RAW":
            status.servo_us = tuple(int(getattr(message, f"servo{i}_raw")) for i in range(1, 9))
            status.servo_time_us = int(message.time_usec)
        elif kind == "STATUSTEXT":
            status.statustext.append((now, int(message.severity), str(message.text)))
        elif kind == "PARAM_VALUE":
            status.params[str(message.param_id)] = float(message.param_value)

    def _autopilot_us(self, companion_ns: int) -> int:
        if not self.clock_map.ready:
            return 0
        return max(0, self.clock_map.to_autopilot_ns(companion_ns) // 1000)

    def _boot_ms(self, companion_ns: int) -> int:
        return (self._autopilot_us(companion_ns) // 1000) & 0xFFFFFFFF
