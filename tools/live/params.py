"""The ArduRover parameters berth's live runner needs, and their check against the vehicle.

Sources (ArduPilot/ardupilot): VISO_* in libraries/AP_VisualOdom/AP_VisualOdom.cpp,
EK3_SRC1_* in libraries/AP_NavEKF/AP_NavEKF_Source.cpp (6 = ExternalNav), SYSID_MYGCS /
RC_OVERRIDE_TIME / PILOT_STEER_TYPE / FS_GCS_* in Rover/Parameters.cpp and
libraries/RC_Channel, FRAME_CLASS 2 = boat.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

__all__ = ["BERTH_PARAMETERS", "Parameter", "check_parameters", "format_parameters"]


@dataclass(frozen=True)
class Parameter:
    """One parameter berth wants set, and why."""

    name: str
    value: float
    why: str


BERTH_PARAMETERS: tuple[Parameter, ...] = (
    Parameter("FRAME_CLASS", 2, "boat"),
    Parameter("SERVO1_FUNCTION", 73, "left throttle (skid steering)"),
    Parameter("SERVO3_FUNCTION", 74, "right throttle (skid steering)"),
    Parameter("PILOT_STEER_TYPE", 1, "two paddles: RC1 input = left motor, RC3 = right"),
    Parameter("SYSID_MYGCS", 255, "RC overrides are accepted only from this system id "
              "(MAV_GCS_SYSID in 4.7); berth speaks as 255"),
    Parameter("RC_OVERRIDE_TIME", 0.15, "overrides lapse to the transmitter's trim 0.15 s "
              "after a link loss (default 3 s): the only neutral a lost companion gets; "
              "berth refreshes them at >= 20 Hz"),
    Parameter("FS_GCS_ENABLE", 1, "HOLD when the companion's heartbeats stop"),
    Parameter("FS_GCS_TIMEOUT", 5, "s without companion heartbeats, then FS_TIMEOUT (1.5 s) "
              "more, before HOLD (default; the slow backstop, >= 3 s by its ranges)"),
    Parameter("FS_ACTION", 2, "failsafe action HOLD"),
    Parameter("VISO_TYPE", 1, "external navigation over MAVLink"),
    Parameter("VISO_DELAY_MS", 10, "ODOMETRY lag, ms: berth carries each pose to its send "
              "time through the IMU, so only the link's delay is left"),
    Parameter("VISO_POS_M_NSE", 0.02, "floor on the position noise, m"),
    Parameter("VISO_YAW_M_NSE", 0.05, "floor on the yaw noise, rad"),
    Parameter("VISO_QUAL_MIN", 10, "drop ODOMETRY berth marks unhealthy (quality < 10)"),
    Parameter("EK3_SRC1_POSXY", 6, "horizontal position from ExternalNav"),
    Parameter("EK3_SRC1_VELXY", 6, "horizontal velocity from ExternalNav"),
    Parameter("EK3_SRC1_YAW", 6, "yaw from ExternalNav (no compass near steel docks)"),
)
"""What `berth live --print-params` prints and checks at start."""


def format_parameters(parameters: tuple[Parameter, ...] = BERTH_PARAMETERS) -> str:
    """Return the parameters as a MAVProxy/Mission Planner .param file with comments."""
    width = max(len(p.name) for p in parameters)
    return "\n".join(f"{p.name:<{width}} {p.value:g}  # {p.why}" for p in parameters) + "\n"


def check_parameters(received: Mapping[str, float],
                     parameters: tuple[Parameter, ...] = BERTH_PARAMETERS
                     ) -> list[dict[str, object]]:
    """Compare the vehicle's PARAM_VALUEs with what berth needs.

    Returns:
        One record per parameter: name, wanted, actual (None if not received), ok.
    """
    out: list[dict[str, object]] = []
    for p in parameters:
        actual = received.get(p.name)
        ok = actual is not None and math.isclose(actual, p.value, rel_tol=1e-6, abs_tol=1e-6)
        out.append({"name": p.name, "wanted": p.value, "actual": actual, "ok": ok})
    return out
