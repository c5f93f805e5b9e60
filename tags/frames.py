"""berth's frames and conventions, written once (see DESIGN.md, "Frames and conventions").

Frames:
    map        earth-fixed, origin at the dock mouth on the waterline, z up, +x out of the
               dock into the pool, y = z x x. Heading psi from +x, counter-clockwise.
               The docked pose is (x, y, psi) = (0, 0, pi).
    base_link  body frame at the autopilot: x forward, y left, z up (REP-103, "FLU").
    cg         centre of gravity, a fixed offset from base_link (same axes).
    cg_ned     the thesis's body frame: x forward, y right, z down ("FRD").
    camera     optical frame: z forward, x right, y down.
    tag        origin at the tag centre, x right and y up as seen facing the tag, z toward
               the viewer.

MAVLink/ArduPilot speak NED (local frame) and FRD (body); `enu_*` / `ned_*` helpers
convert. The thesis's 3-DOF model uses body velocities (u, v, r) in cg_ned and the map
pose (x, y, theta); `thesis_J` is its Jacobian, and `ned_body_to_flu` maps its body
quantities into ours.
"""

from __future__ import annotations

import math
from typing import Any

import gtsam
import numpy as np

from tags.types import FloatArray, Mat3, Pose3, Vec3

__all__ = [
    "GRAVITY_MPS2",
    "R_BASE_OPTICAL",
    "R_ENU_NED",
    "R_FLU_FRD",
    "enu_to_ned",
    "flu_to_frd",
    "heading_of",
    "ned_body_to_flu",
    "pose2d_to_pose3",
    "pose3_from_matrix",
    "pose3_from_tq",
    "pose3_to_pose2d",
    "pose3_to_tq",
    "quat_xyzw_from_rot",
    "rot_from_quat_xyzw",
    "tag_corners_in_tag_frame",
    "thesis_J",
    "wrap_angle",
]

GRAVITY_MPS2 = 9.80665
"""Standard gravity, m/s^2 (map z is up, so gravity is (0, 0, -g) in map)."""

# Columns are the optical axes expressed in base_link: x_opt = -y_base (right),
# y_opt = -z_base (down), z_opt = +x_base (forward).
R_BASE_OPTICAL: Mat3 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""Rotation of a forward-looking camera's optical frame in base_link."""

# ENU <-> NED swaps x/y and negates z; the matrix is its own inverse.
R_ENU_NED: Mat3 = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""Maps NED vectors to ENU (and ENU to NED)."""

# FLU <-> FRD negates y and z; its own inverse too.
R_FLU_FRD: Mat3 = np.diag([1.0, -1.0, -1.0])


def wrap_angle(angle_rad: float | FloatArray) -> float | FloatArray:
    """Wrap an angle (or array of angles) into [-pi, pi).

    Args:
        angle_rad: angle(s), rad.

    Returns:
        The equivalent angle(s) in [-pi, pi), rad.
    """
    # (a + pi) mod 2pi - pi keeps the branch cut at +pi, consistently for arrays.
    if type(angle_rad) is float:
        # Python's float % follows np.mod exactly (sign of the divisor, same fmod); this
        # path is the control loop's, thousands of calls a second.
        return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi
    wrapped = np.mod(np.asarray(angle_rad, dtype=float) + math.pi, 2.0 * math.pi) - math.pi
    if np.ndim(wrapped) == 0:
        return float(wrapped)
    return wrapped


def rot_from_quat_xyzw(quat_xyzw: FloatArray) -> Mat3:
    """Return the rotation matrix of a unit quaternion given as (qx, qy, qz, qw).

    Raises:
        ValueError: if the quaternion is not finite or has zero norm.
    """
    q = np.asarray(quat_xyzw, dtype=float).reshape(4)
    norm = float(np.linalg.norm(q))
    if not np.all(np.isfinite(q)) or norm < 1e-9:
        raise ValueError(f"quaternion {q.tolist()} is not a rotation")
    qx, qy, qz, qw = q / norm
    return np.asarray(gtsam.Rot3.Quaternion(qw, qx, qy, qz).matrix())


def quat_xyzw_from_rot(R: Mat3) -> FloatArray:
    """Return (qx, qy, qz, qw) of a rotation matrix, with qw >= 0."""
    q: Any = gtsam.Rot3(np.asarray(R, dtype=float)).toQuaternion()
    out = np.array([q.x(), q.y(), q.z(), q.w()])
    return out if out[3] >= 0 else -out


def pose3_from_tq(translation_m: FloatArray, quat_xyzw: FloatArray) -> Pose3:
    """Build a `gtsam.Pose3` from a translation (m) and a quaternion (qx, qy, qz, qw)."""
    R = rot_from_quat_xyzw(quat_xyzw)
    return gtsam.Pose3(gtsam.Rot3(R), np.asarray(translation_m, dtype=float).reshape(3))


def pose3_to_tq(pose: Pose3) -> tuple[Vec3, FloatArray]:
    """Return (translation m, quaternion xyzw) of a `gtsam.Pose3`."""
    return np.asarray(pose.translation(), dtype=float), quat_xyzw_from_rot(
        pose.rotation().matrix()
    )


def pose3_from_matrix(T: FloatArray) -> Pose3:
    """Build a `gtsam.Pose3` from a 4x4 homogeneous matrix."""
    return gtsam.Pose3(np.asarray(T, dtype=float))


def pose2d_to_pose3(
    x_m: float, y_m: float, heading_rad: float, z_m: float = 0.0,
    roll_rad: float = 0.0, pitch_rad: float = 0.0,
) -> Pose3:
    """Return T_map_base for a planar pose (x, y, heading) with optional z, roll, pitch.

    Rotation is yaw-pitch-roll (Z-Y-X, intrinsic), heading measured from +x CCW.
    """
    R = gtsam.Rot3.Ypr(heading_rad, pitch_rad, roll_rad)
    return gtsam.Pose3(R, np.array([x_m, y_m, z_m]))


def heading_of(T_map_base: Pose3) -> float:
    """Return the heading (yaw about map z, CCW from +x) of a pose, rad in [-pi, pi)."""
    R = T_map_base.rotation().matrix()
    # The body x axis projected onto the map plane defines heading, robust to roll/pitch.
    return float(wrap_angle(math.atan2(R[1, 0], R[0, 0])))


def pose3_to_pose2d(T_map_base: Pose3) -> tuple[float, float, float]:
    """Return (x m, y m, heading rad) of a pose."""
    t = T_map_base.translation()
    return float(t[0]), float(t[1]), heading_of(T_map_base)


def enu_to_ned(v_enu: FloatArray) -> FloatArray:
    """Convert a vector (or Nx3 array) between ENU and NED (the map is its own inverse)."""
    return np.asarray(v_enu, dtype=float) @ R_ENU_NED.T


def flu_to_frd(v_flu: FloatArray) -> FloatArray:
    """Convert a body vector (or Nx3 array) between FLU and FRD (its own inverse)."""
    return np.asarray(v_flu, dtype=float) @ R_FLU_FRD.T


def ned_body_to_flu(u_v_r: FloatArray) -> FloatArray:
    """Map thesis body quantities (u, v, r) in cg_ned to berth's FLU (u, v, r).

    Forward speed is unchanged; lateral speed and yaw rate change sign (y right vs left,
    z down vs up). The same map applies to forces (F_x, F_y, T_z). Its own inverse.
    """
    u, v, r = np.asarray(u_v_r, dtype=float)
    return np.array([u, -v, -r])


def thesis_J(theta_rad: float) -> Mat3:
    """The thesis's Jacobian mapping cg_ned body rates (u, v, r) to (x', y', theta').

    J = [[cos t, sin t, 0], [sin t, -cos t, 0], [0, 0, -1]]: it equals our planar
    rotation applied after `ned_body_to_flu`, so heading theta is CCW in map.
    """
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def tag_corners_in_tag_frame(size_m: float) -> FloatArray:
    """Return the 4 corners (4x3) of a tag's black square in the tag frame.

    Order: top-left, top-right, bottom-right, bottom-left as seen facing the tag (the
    order OpenCV aruco returns and `SOLVEPNP_IPPE_SQUARE` expects), x right, y up.

    Args:
        size_m: side of the black square, m.
    """
    h = 0.5 * size_m
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
