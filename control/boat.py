"""The boat description from boat.yaml: rigid body, drag, thrusters, motors and the rig."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tags.errors import ConfigError
from tags.rig import RigConfig, rig_from_fields
from tags.types import Vec3
from tags.yamlio import Fields, load_yaml

__all__ = ["BoatConfig", "MotorModel", "load_boat"]


@dataclass(frozen=True)
class MotorModel:
    """Throttle -> thrust of one pair of brushed motors (thesis Figure 11).

    Attributes:
        max_thrust_n: thrust of the left motor at full throttle and full battery, N.
        dead_zone: throttle fraction below which the motor does not turn (0.25).
        left_gain, right_gain: relative slopes above the dead zone.
        right_gain_low: right motor slope below `low_throttle` (weaker there).
        low_throttle: throttle fraction where the right motor's slope changes (0.5).
        nominal_voltage_v, sag_v_per_min: battery voltage and its sag; thrust scales
            with (V / V_nominal)^2.
        reverse_fraction: thrust in reverse relative to forward.
    """

    max_thrust_n: float
    dead_zone: float
    left_gain: float
    right_gain: float
    right_gain_low: float
    low_throttle: float
    nominal_voltage_v: float
    sag_v_per_min: float
    reverse_fraction: float


@dataclass(frozen=True)
class BoatConfig:
    """Everything the dynamics and estimators need to know about the boat.

    Attributes:
        mass_kg, izz_kgm2: rigid-body mass and yaw inertia about the cg.
        length_m, beam_m, draft_m: hull dimensions.
        thruster_separation_m: d_sep of the thesis's allocation.
        drag: D1..D5 of the thesis's drag matrix (cg_ned convention, SI).
        cg_offset_m: position of the cg in base_link, m.
        motor: the throttle -> thrust model.
        rig: camera/IMU extrinsics and IMU noise.
    """

    mass_kg: float
    izz_kgm2: float
    length_m: float
    beam_m: float
    draft_m: float
    thruster_separation_m: float
    drag: tuple[float, float, float, float, float]
    cg_offset_m: Vec3
    motor: MotorModel
    rig: RigConfig


def load_boat(path: str | Path) -> BoatConfig:
    """Load boat.yaml.

    Raises:
        ConfigError: naming the file and field.
    """
    fields = Fields(load_yaml(path), path)
    drag = fields.vector("drag", 5)
    motor = fields.sub("motor")
    dead_zone = motor.number("dead_zone", lo=0.0, hi=0.9)
    try:
        rig = rig_from_fields(fields)
    except ValueError as exc:
        raise ConfigError(str(path), "T_base_cam", str(exc)) from exc
    return BoatConfig(
        mass_kg=fields.number("mass", positive=True),
        izz_kgm2=fields.number("izz", positive=True),
        length_m=fields.number("length", positive=True),
        beam_m=fields.number("beam", positive=True),
        draft_m=fields.number("draft", positive=True),
        thruster_separation_m=fields.number("thruster_separation", positive=True),
        drag=(float(drag[0]), float(drag[1]), float(drag[2]), float(drag[3]), float(drag[4])),
        cg_offset_m=fields.vector("cg_offset", 3, default=[0.0, 0.0, 0.0]),
        motor=MotorModel(
            max_thrust_n=motor.number("max_thrust", positive=True),
            dead_zone=dead_zone,
            left_gain=motor.number("left_gain", positive=True),
            right_gain=motor.number("right_gain", positive=True),
            right_gain_low=motor.number("right_gain_low", positive=True),
            low_throttle=motor.number("low_throttle", lo=dead_zone, hi=1.0),
            nominal_voltage_v=motor.number("nominal_voltage", positive=True),
            sag_v_per_min=motor.number("sag_v_per_min", lo=0.0),
            reverse_fraction=motor.number("reverse_fraction", lo=0.0, hi=1.0),
        ),
        rig=rig,
    )

