"""What `berth vehicle-sim` runs with: parameters, faults, endpoints."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from control.boat import BoatConfig
from control.contact import Walls
from tools.vehicle.camera import FastCamera

__all__ = ["ARDUROVER_DEFAULTS", "FAULT_KINDS", "SPAN_US", "STEP_S", "TRIM_US", "Fault",
           "VehicleSimConfig"]

ARDUROVER_DEFAULTS: dict[str, float] = {
    "SYSID_THISMAV": 1, "SYSID_MYGCS": 255, "FRAME_CLASS": 2, "SERVO1_FUNCTION": 73,
    "SERVO3_FUNCTION": 74, "RCMAP_ROLL": 1, "RCMAP_THROTTLE": 3, "PILOT_STEER_TYPE": 0,
    "RC_OVERRIDE_TIME": 3.0, "FS_GCS_ENABLE": 0, "FS_GCS_TIMEOUT": 5.0, "FS_TIMEOUT": 1.5,
    "FS_ACTION": 2, "FS_THR_ENABLE": 1, "VISO_TYPE": 0, "VISO_DELAY_MS": 10, "VISO_POS_M_NSE": 0.2,
    "VISO_YAW_M_NSE": 0.2, "VISO_QUAL_MIN": 0, "EK3_SRC1_POSXY": 3, "EK3_SRC1_VELXY": 3,
    "EK3_SRC1_POSZ": 1, "EK3_SRC1_YAW": 1, "LOIT_RADIUS": 2.0,
}
"""ArduRover defaults (plus this rig's frame and servo functions) the simulator starts from."""
TRIM_US = 1500
SPAN_US = 400
STEP_S = 0.005
FAULT_KINDS = ("camera-stall", "camera-blind", "imu-stop", "link-loss")


@dataclass(frozen=True)
class Fault:
    """A fault the world injects: KIND from START s for DURATION s, counted from the first
    command (RC override or GUIDED target) received while armed."""

    kind: str
    start_s: float
    duration_s: float


@dataclass
class VehicleSimConfig:
    """How to run the simulator.

    Attributes:
        listen: MAVProxy-style endpoint to listen on (udp:HOST:PORT or tcp:HOST:PORT).
        camera_port: UDP port of the camera channel (on the listen host).
        boat, walls: the boat and the pool's walls (None: open water).
        fast_camera: the camera model (None: no camera).
        start_xy_heading: base_link start pose (m, m, rad).
        camera_rate_hz: camera frame rate, Hz.
        params: parameter overrides on top of ARDUROVER_DEFAULTS.
        signing_key: MAVLink2 key file (0600) or None.
        allow_unsigned: accept unsigned messages while signing.
        faults: faults to inject.
        max_duration_s: stop after this long, s.
        clock_drift_ppm: autopilot clock rate error, ppm (tests the companion's clock map).
        seed: noise seed.
        truth_tum: write base_link truth at each camera frame's stamp here (TUM).
        rc_receiver: an RC receiver is connected (a person's transmitter, sticks centred):
            a lapsed override returns the channel to trim; without one it keeps the last
            override until a failsafe (see tools/vehicle/autopilot.py).
    """

    listen: str
    camera_port: int
    boat: BoatConfig
    walls: Walls | None
    fast_camera: FastCamera | None
    start_xy_heading: tuple[float, float, float] = (1.5, 0.0, math.pi)
    camera_rate_hz: float = 20.0
    params: dict[str, float] = field(default_factory=dict)
    signing_key: str | None = None
    allow_unsigned: bool = False
    faults: tuple[Fault, ...] = ()
    max_duration_s: float = 60.0
    clock_drift_ppm: float = 0.0
    seed: int = 0
    truth_tum: str | None = None
    rc_receiver: bool = True


