"""What the live runner sends: ODOMETRY fields from an estimate, thrust as RC or GUIDED.

Thrust (the choice and its trade-offs):
- RC override in MANUAL (default). With PILOT_STEER_TYPE = 1 (two paddles) the left
  motor follows the steering input channel and the right motor the throttle input
  channel (boat.yaml `mavlink: {left_channel: 1, right_channel: 3}`), so berth's
  per-motor throttles (dead-zone compensated, from the controller's (F, T)) reach the
  ESCs unchanged and the thesis's controller runs as designed. Costs: ArduPilot's own
  failsafes see only "a pilot"; an override outlives a dead link for RC_OVERRIDE_TIME
  (berth recommends 0.15 s, refreshing at 25 Hz), and then falls back to the RC
  receiver (a transmitter at trim): without a receiver ArduPilot keeps the last
  override until its radio failsafe (0.5 s + FS_TIMEOUT), so the boat needs one bound.
  berth sends explicit neutrals on any fault it can see.
- GUIDED velocity + yaw-rate targets (`--thrust guided`, type mask 1511). ArduPilot's
  speed and turn-rate controllers close the loop (and EKF3 must be healthy, with an
  origin). Costs: berth's controller becomes an outer loop, its force/torque are mapped
  to a speed and a yaw rate; a lapsed target (3 s) makes the boat *loiter*, which in a
  pool means driving back toward the loiter point, not stopping, so berth switches to
  HOLD on faults instead.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from control.allocation import allocate
from control.boat import BoatConfig
from control.mavlink import throttle_to_pwm
from tags.frames import R_FLU_FRD
from tags.types import FloatArray, ImuSample, StateEstimate
from tags.yamlio import Fields, load_yaml

__all__ = ["ChannelMap", "OdometryFields", "load_channel_map", "neutral_channels",
           "odometry_fields", "propagate", "quality_pct", "thrust_channels"]

_FLIP = R_FLU_FRD  # FLU <-> FRD (and map z-up <-> the LOCAL_FRD frame)


@dataclass(frozen=True)
class ChannelMap:
    """RC input channels of the two motors (boat.yaml `mavlink:`) and the PWM scale."""

    left_channel: int = 1
    right_channel: int = 3
    trim_us: int = 1500
    span_us: int = 400


def load_channel_map(boat_yaml: Path) -> ChannelMap:
    """Read boat.yaml's optional `mavlink:` block (defaults: channels 1 and 3)."""
    fields = Fields(load_yaml(boat_yaml), boat_yaml)
    raw = fields.raw("mavlink", None)
    if raw is None:
        return ChannelMap()
    sub = fields.sub("mavlink")
    return ChannelMap(int(sub.number("left_channel", lo=1, hi=8)),
                      int(sub.number("right_channel", lo=1, hi=8)),
                      int(sub.number("trim_us", lo=1000, hi=2000)) if "trim_us" in raw else 1500,
                      int(sub.number("span_us", lo=100, hi=500)) if "span_us" in raw else 400)


def thrust_channels(force_n: float, torque_nm: float, boat: BoatConfig,
                    channels: ChannelMap) -> tuple[dict[int, int], tuple[float, float]]:
    """Return the RC overrides (channel -> us) and (left, right) throttles of (F, T)."""
    # The closed-loop simulation's allocator (torque within what the motors give at zero
    # net force, dead zone through the motor model's inverse), so the boat gets the
    # throttles that `berth dock-mc` measured.
    allocation = allocate(force_n, torque_nm, boat)
    left, right = allocation.throttle_left, allocation.throttle_right
    return ({channels.left_channel: throttle_to_pwm(left, channels.trim_us, channels.span_us),
             channels.right_channel: throttle_to_pwm(right, channels.trim_us, channels.span_us)},
            (left, right))


def neutral_channels(channels: ChannelMap, release: bool = False) -> dict[int, int]:
    """Return explicit neutral overrides, or releases (0) of both channels."""
    value = 0 if release else channels.trim_us
    return {channels.left_channel: value, channels.right_channel: value}


@dataclass(frozen=True)
class OdometryFields:
    """ODOMETRY's pose, twist and covariances in LOCAL_FRD / BODY_FRD."""

    position_m: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    velocity_body_mps: tuple[float, float, float]
    rates_radps: tuple[float, float, float]
    pose_covariance: tuple[float, ...]
    velocity_covariance: tuple[float, ...]


def _upper21(cov: np.ndarray) -> tuple[float, ...]:
    rows, cols = np.triu_indices(6)
    return tuple(float(v) for v in cov[rows, cols])


def odometry_fields(estimate: StateEstimate, speed_sigma_mps: float = 0.05) -> OdometryFields:
    """Convert an estimate (map z-up, base_link FLU) to ODOMETRY's FRD frames.

    The pose covariance (gtsam: body tangent, rotation first) becomes the parent-frame
    (x, y, z, roll, pitch, yaw) covariance ODOMETRY carries; EKF3 reads its [0], [6], [11]
    (position) and [15], [18], [20] (angles) entries. Unknown (NaN) covariance is sent as
    NaN, which ArduPilot treats as "use the VISO_*_M_NSE floors".
    """
    R = np.asarray(estimate.T_map_base.rotation().matrix(), dtype=float)
    p = np.asarray(estimate.T_map_base.translation(), dtype=float)
    R_frd = _FLIP @ R @ _FLIP
    from scipy.spatial.transform import Rotation

    qx, qy, qz, qw = Rotation.from_matrix(R_frd).as_quat()
    velocity_body = _FLIP @ R.T @ np.asarray(estimate.velocity_map_mps, dtype=float)
    rates = _FLIP @ np.asarray(estimate.angular_velocity_base_radps, dtype=float)
    cov = np.asarray(estimate.covariance, dtype=float)
    # gtsam order (rot, trans) in the body frame -> (trans, rot) in the FRD parent frame.
    J = np.zeros((6, 6))
    J[0:3, 3:6] = _FLIP @ R
    J[3:6, 0:3] = _FLIP
    pose_cov = J @ cov @ J.T
    speed_var = speed_sigma_mps ** 2
    vel_cov = np.diag([speed_var] * 3 + [1e-2] * 3)
    return OdometryFields(
        tuple(float(v) for v in _FLIP @ p),  # type: ignore[arg-type]
        (float(qw), float(qx), float(qy), float(qz)),
        tuple(float(v) for v in velocity_body),  # type: ignore[arg-type]
        tuple(float(v) for v in rates),  # type: ignore[arg-type]
        _upper21(pose_cov), _upper21(vel_cov))


def quality_pct(lost: bool, position_sigma_m: float) -> int:
    """Return ODOMETRY quality: 0 lost, else 100 at 1 cm sigma falling to 10 at 30 cm."""
    if lost or not math.isfinite(position_sigma_m):
        return 0
    return int(max(10, min(100, round(100 - (position_sigma_m - 0.01) * 310))))


def propagate(latest: StateEstimate | None, imu: Iterable[ImuSample], now_ns: int,
              R_base_imu: FloatArray, max_age_s: float = 1.0) -> StateEstimate | None:
    """Carry an estimate to `now_ns` through the IMU samples that came after it.

    The boat is level (3-DOF): each sample's yaw rate turns the heading and its
    horizontal specific force (which is the acceleration when level) changes the map
    velocity, over the interval that ends at the sample (accelerometer bias is ignored:
    the horizon is the IMU's lag behind the estimator, ~0.1 s). Past the newest sample
    the velocity and yaw rate are held.

    Args:
        latest: the estimator's newest estimate (its IMU-rate prediction).
        imu: IMU samples (IMU frame, FLU) in stamp order; older ones are skipped.
        now_ns: the time to carry it to, ns (companion clock).
        R_base_imu: rotation of the IMU frame in base_link (3x3).
        max_age_s: older estimates give None.

    Returns:
        The estimate at `now_ns`, or None when there is none, it is lost, or it is older
        than `max_age_s` (then nothing is sent and EKF3 times the source out).
    """
    from dataclasses import replace

    from tags.frames import pose2d_to_pose3, pose3_to_pose2d

    if latest is None or latest.lost or now_ns - latest.stamp_ns > max_age_s * 1e9:
        return None
    x, y, heading = pose3_to_pose2d(latest.T_map_base)
    v = np.array(latest.velocity_map_mps, dtype=float)
    w = np.array(latest.angular_velocity_base_radps, dtype=float)
    t_ns = latest.stamp_ns
    for sample in imu:
        if sample.stamp_ns <= t_ns:
            continue
        if sample.stamp_ns > now_ns:
            break
        dt = (sample.stamp_ns - t_ns) * 1e-9
        w = R_base_imu @ np.asarray(sample.gyro_radps, dtype=float)
        f_base = R_base_imu @ np.asarray(sample.accel_mps2, dtype=float)
        c, s = math.cos(heading), math.sin(heading)
        a_map = np.array([c * f_base[0] - s * f_base[1], s * f_base[0] + c * f_base[1]])
        # p += v dt + a dt^2 / 2; v += a dt; psi += r dt
        x += v[0] * dt + 0.5 * a_map[0] * dt * dt
        y += v[1] * dt + 0.5 * a_map[1] * dt * dt
        v[:2] += a_map * dt
        heading += float(w[2]) * dt
        t_ns = sample.stamp_ns
    dt = (now_ns - t_ns) * 1e-9
    x, y, heading = x + v[0] * dt, y + v[1] * dt, heading + float(w[2]) * dt
    z = float(np.asarray(latest.T_map_base.translation())[2])
    return replace(latest, stamp_ns=now_ns, T_map_base=pose2d_to_pose3(x, y, heading, z_m=z),
                   velocity_map_mps=v, angular_velocity_base_radps=w)
