"""The boat's sensor rig from boat.yaml: camera and IMU extrinsics and IMU noise.

Only the keys that estimators need live here (DESIGN.md fixes their names, since other
tools write them); the dynamics part of boat.yaml is `control.boat`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gtsam
import numpy as np

from tags.errors import ConfigError
from tags.frames import pose3_from_tq, pose3_to_tq
from tags.types import Pose3
from tags.yamlio import Fields, listed, load_yaml

__all__ = ["ImuNoise", "RigConfig", "load_rig", "pose_to_yaml", "rig_from_fields"]


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time IMU noise (Kalibr / boat.yaml conventions).

    Attributes:
        gyro_noise_density: rad/s/sqrt(Hz).
        accel_noise_density: m/s^2/sqrt(Hz).
        gyro_random_walk: rad/s^2/sqrt(Hz).
        accel_random_walk: m/s^3/sqrt(Hz).
    """

    gyro_noise_density: float = 0.005
    accel_noise_density: float = 0.05
    gyro_random_walk: float = 1.0e-4
    accel_random_walk: float = 1.0e-3


@dataclass(frozen=True)
class RigConfig:
    """Sensor extrinsics: camera optical frame, IMU frame and odometry child frame in base_link.

    `T_base_odom` (optional key, identity when absent) is the pose of the frame an
    odometry source reports its twist in (its child_frame_id) in base_link.
    """

    T_base_cam: Pose3
    T_base_imu: Pose3
    imu: ImuNoise
    T_base_odom: Pose3 = field(default_factory=gtsam.Pose3)


def _pose(fields: Fields, key: str) -> Pose3:
    sub = fields.sub(key)
    translation = sub.vector("translation", 3)
    quat = sub.vector("rotation_xyzw", 4)
    if abs(float(np.linalg.norm(quat)) - 1.0) > 1e-3:
        norm = float(np.linalg.norm(quat))
        raise sub.error("rotation_xyzw", f"must be a unit quaternion, got {listed(quat)} "
                        f"(norm {norm:.4f})")
    return pose3_from_tq(translation, quat)


def pose_to_yaml(pose: Pose3) -> dict[str, Any]:
    """Return a pose as boat.yaml writes it: {translation, rotation_xyzw}."""
    t, q = pose3_to_tq(pose)
    return {"translation": [round(float(v), 9) for v in t],
            "rotation_xyzw": [round(float(v), 12) for v in q]}


def rig_from_fields(fields: Fields) -> RigConfig:
    """Read the rig keys from an already loaded boat.yaml."""
    imu = fields.sub("imu")
    return RigConfig(
        T_base_cam=_pose(fields, "T_base_cam"),
        T_base_imu=_pose(fields, "T_base_imu"),
        imu=ImuNoise(
            gyro_noise_density=imu.number("gyro_noise_density", positive=True),
            accel_noise_density=imu.number("accel_noise_density", positive=True),
            gyro_random_walk=imu.number("gyro_random_walk", positive=True),
            accel_random_walk=imu.number("accel_random_walk", positive=True),
        ),
        T_base_odom=_pose(fields, "T_base_odom") if fields.has("T_base_odom")
        else gtsam.Pose3(),
    )


def load_rig(path: str | Path) -> RigConfig:
    """Load the sensor rig from a boat.yaml.

    Raises:
        ConfigError: naming the file and field on any problem.
    """
    try:
        return rig_from_fields(Fields(load_yaml(path), path))
    except ValueError as exc:  # a degenerate quaternion caught by the frames module
        raise ConfigError(str(path), "", str(exc)) from exc
