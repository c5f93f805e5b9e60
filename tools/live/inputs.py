"""What the live runner reads from MAVLink: IMU samples and the autopilot's clock.

IMU messages become `ImuSample`s in berth's IMU frame (FLU) stamped on the companion's
clock; the streamed messages that carry the autopilot's time at sending (SERVO_OUTPUT_RAW,
SYSTEM_TIME) give the watchdog its evidence clock for the IMU (tools/live/watchdog.py).
TIMESYNC replies do not: an autopilot answers them on receipt, ahead of stream messages
already queued, so their time can run ahead of samples still on the way.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from control.mavlink import ClockMap
from tags.frames import GRAVITY_MPS2, flu_to_frd
from tags.types import ImuSample

__all__ = ["G_MPS2", "IMU_MESSAGES", "imu_sample", "imu_stamp_ns", "unwrap_us", "vehicle_time_ns"]

IMU_MESSAGES = {"HIGHRES_IMU": 105, "SCALED_IMU": 26, "RAW_IMU": 27}
"""IMU message names berth reads, and their MAVLink ids (for SET_MESSAGE_INTERVAL)."""
G_MPS2 = GRAVITY_MPS2


def unwrap_us(raw_us: int, reference_us: int, bits: int = 32) -> int:
    """Return the full autopilot time of a `bits`-wide stamp nearest `reference_us`, us."""
    span = 1 << bits
    return reference_us + ((raw_us - reference_us + span // 2) % span) - span // 2


def imu_stamp_ns(message: Any) -> int | None:
    """Return an IMU message's stamp on the autopilot's clock, ns (None for others)."""
    kind = message.get_type()
    if kind in ("HIGHRES_IMU", "RAW_IMU"):
        return int(message.time_usec) * 1000
    if kind == "SCALED_IMU":
        return int(message.time_boot_ms) * 1_000_000
    return None


def imu_sample(message: Any, clock_map: ClockMap) -> ImuSample | None:
    """Return the IMU sample of a HIGHRES_IMU / SCALED_IMU / RAW_IMU message.

    Returns None for other messages and before the clock map has a sample (the stamp
    could not be placed on the companion clock).
    """
    kind = message.get_type()
    if kind == "HIGHRES_IMU":
        stamp_us = int(message.time_usec)
        accel = np.array([message.xacc, message.yacc, message.zacc], dtype=float)
        gyro = np.array([message.xgyro, message.ygyro, message.zgyro], dtype=float)
    elif kind in ("SCALED_IMU", "RAW_IMU"):
        stamp_us = (int(message.time_boot_ms) * 1000 if kind == "SCALED_IMU"
                    else int(message.time_usec))
        accel = np.array([message.xacc, message.yacc, message.zacc]) * G_MPS2 / 1000.0
        gyro = np.array([message.xgyro, message.ygyro, message.zgyro]) / 1000.0
    else:
        return None
    if not clock_map.ready:
        return None
    stamp_ns = clock_map.to_companion_ns(stamp_us * 1000)
    # ArduPilot's IMU axes are FRD; berth's IMU frame is FLU (REP-103).
    return ImuSample(stamp_ns, flu_to_frd(accel), flu_to_frd(gyro))


def vehicle_time_ns(message: Any, clock_map: ClockMap, arrival_ns: int) -> int | None:
    """Return the autopilot time a streamed non-IMU message carries (autopilot clock), ns.

    SERVO_OUTPUT_RAW's 32-bit microseconds are unwrapped against the clock map's
    estimate at arrival. None for messages without an autopilot time, or before the
    clock map is ready.
    """
    if not clock_map.ready:
        return None
    kind = message.get_type()
    if kind == "SERVO_OUTPUT_RAW":
        reference_us = clock_map.to_autopilot_ns(arrival_ns) // 1000
        autopilot_ns = unwrap_us(int(message.time_usec), reference_us) * 1000
    elif kind == "SYSTEM_TIME":
        autopilot_ns = int(message.time_boot_ms) * 1_000_000
    else:
        return None
    return autopilot_ns
