"""Full 6-DOF base_link motion: the planar simulation plus wave bobbing, with exact derivatives.

The 3-DOF boat model gives the planar pose (x, y, psi) of base_link at every simulation
step. Waves add roll, pitch and heave, each a sum of a few sinusoids with seeded phases.
The pose is

    p_map_base(t) = (x(t), y(t), z(t)),   R_map_base(t) = Rz(psi) Ry(theta) Rx(phi)

(yaw-pitch-roll, as `tags.frames.pose2d_to_pose3`). x, y and psi are quintic
interpolating splines through the simulation samples, so velocity, acceleration (and
jerk) are continuous and known analytically; the bobbing is analytic. The IMU, camera and
drone are all evaluated on this one continuous trajectory, so they agree exactly.

Angular velocity in base_link (Euler-rate kinematics of Z-Y-X angles):

    w = Rx^T Ry^T e_z psi' + Rx^T e_y theta' + e_x phi'

and its derivative, by the product rule with d(Rx^T)/dt = -[e_x phi']x Rx^T, is in
`_angular_velocity_and_acceleration`; tests/tools/test_sim_motion.py checks both against
finite differences of the rotation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline

from tags.frames import GRAVITY_MPS2
from tags.types import FloatArray
from tools.errors import ToolError

__all__ = ["Bobbing", "BodyMotion", "MotionModel", "WaveSettings", "make_bobbing"]

_EX = np.array([1.0, 0.0, 0.0])
_EY = np.array([0.0, 1.0, 0.0])
_EZ = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class WaveSettings:
    """The wave bobbing envelope (thesis: a boat "constantly bobbing over waves").

    Attributes:
        roll_amplitude_rad: bound on |roll|, rad (3 deg).
        pitch_amplitude_rad: bound on |pitch|, rad (3 deg).
        heave_amplitude_m: bound on |heave|, m (1 cm).
        frequency_min_hz, frequency_max_hz: band the components are drawn from, Hz.
        components: sinusoids per channel.
    """

    roll_amplitude_rad: float = math.radians(3.0)
    pitch_amplitude_rad: float = math.radians(3.0)
    heave_amplitude_m: float = 0.01
    frequency_min_hz: float = 0.5
    frequency_max_hz: float = 1.5
    components: int = 3


@dataclass(frozen=True)
class Bobbing:
    """Roll, pitch and heave as sums of sinusoids: value_c(t) = sum_k a_ck sin(2 pi f_ck t + p_ck).

    Attributes:
        amplitudes: (3, K) roll rad, pitch rad, heave m per component.
        frequencies_hz: (3, K) component frequencies, Hz.
        phases_rad: (3, K) component phases, rad.
    """

    amplitudes: FloatArray
    frequencies_hz: FloatArray
    phases_rad: FloatArray

    def evaluate(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return (value, first derivative, second derivative), each (3, N), at times t_s.

        Rows are roll (rad), pitch (rad), heave (m) and their time derivatives.
        """
        t = np.asarray(t_s, dtype=float)
        omega = 2.0 * math.pi * self.frequencies_hz[:, :, None]
        arg = omega * t[None, None, :] + self.phases_rad[:, :, None]
        a = self.amplitudes[:, :, None]
        value = np.sum(a * np.sin(arg), axis=1)
        d1 = np.sum(a * omega * np.cos(arg), axis=1)
        d2 = np.sum(-a * omega**2 * np.sin(arg), axis=1)
        return value, d1, d2


def make_bobbing(settings: WaveSettings, rng: np.random.Generator) -> Bobbing:
    """Draw the bobbing components: random frequencies in the band and random phases.

    The component amplitudes are positive weights summing to the envelope, so the peak
    never exceeds the bound (and comes close to it over a long run).

    Args:
        settings: the envelope.
        rng: the bobbing subsystem's generator.
    """
    k = max(1, settings.components)
    bounds = np.array([settings.roll_amplitude_rad, settings.pitch_amplitude_rad,
                       settings.heave_amplitude_m])
    weights = rng.uniform(0.5, 1.5, size=(3, k))
    weights /= weights.sum(axis=1, keepdims=True)
    frequencies = rng.uniform(settings.frequency_min_hz, settings.frequency_max_hz, size=(3, k))
    phases = rng.uniform(0.0, 2.0 * math.pi, size=(3, k))
    return Bobbing(weights * bounds[:, None], frequencies, phases)


def _rot_x(angle: FloatArray) -> FloatArray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros((len(angle), 3, 3))
    out[:, 0, 0] = 1.0
    out[:, 1, 1], out[:, 1, 2], out[:, 2, 1], out[:, 2, 2] = c, -s, s, c
    return out


def _rot_y(angle: FloatArray) -> FloatArray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros((len(angle), 3, 3))
    out[:, 1, 1] = 1.0
    out[:, 0, 0], out[:, 0, 2], out[:, 2, 0], out[:, 2, 2] = c, s, -s, c
    return out


def _rot_z(angle: FloatArray) -> FloatArray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros((len(angle), 3, 3))
    out[:, 2, 2] = 1.0
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = c, -s, s, c
    return out


def _apply_T(R: FloatArray, v: FloatArray) -> FloatArray:
    """Return R_i^T v_i for stacks R (N, 3, 3) and v (N, 3) or (3,)."""
    v = np.broadcast_to(v, (R.shape[0], 3))
    out: FloatArray = np.einsum("nji,nj->ni", R, v)
    return out


def _angular_velocity_and_acceleration(
    roll: FloatArray, pitch: FloatArray, rates: FloatArray, accels: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Return body angular velocity and acceleration (N, 3) of Z-Y-X Euler angles.

    Args:
        roll, pitch: (N,) angles, rad.
        rates: (3, N) roll', pitch', yaw' in rad/s.
        accels: (3, N) roll'', pitch'', yaw'' in rad/s^2.
    """
    Rx, Ry = _rot_x(roll), _rot_y(pitch)
    d_roll, d_pitch, d_yaw = rates
    dd_roll, dd_pitch, dd_yaw = accels
    # w = Rx^T Ry^T e_z yaw' + Rx^T e_y pitch' + e_x roll'
    ez_in_pitch = _apply_T(Ry, _EZ)            # Ry^T e_z
    ez_body = _apply_T(Rx, ez_in_pitch)        # Rx^T Ry^T e_z
    ey_body = _apply_T(Rx, _EY)                # Rx^T e_y
    ex = np.broadcast_to(_EX, ez_body.shape)
    omega = ez_body * d_yaw[:, None] + ey_body * d_pitch[:, None] + ex * d_roll[:, None]
    # d/dt (Rx^T a) = -roll' e_x x (Rx^T a) + Rx^T a';  d/dt (Ry^T e_z) = -pitch' e_y x Ry^T e_z.
    d_ez_body = (-np.cross(ex * d_roll[:, None], ez_body)
                 + _apply_T(Rx, -np.cross(np.broadcast_to(_EY, ez_in_pitch.shape)
                                          * d_pitch[:, None], ez_in_pitch)))
    d_ey_body = -np.cross(ex * d_roll[:, None], ey_body)
    alpha = (ez_body * dd_yaw[:, None] + d_ez_body * d_yaw[:, None]
             + ey_body * dd_pitch[:, None] + d_ey_body * d_pitch[:, None]
             + ex * dd_roll[:, None])
    return omega, alpha


@dataclass(frozen=True)
class BodyMotion:
    """Dense samples of base_link's motion in map (every array has N rows).

    Attributes:
        t_s: sample times, s from the start of the run.
        position_map_m: (N, 3) base_link position in map, m.
        R_map_base: (N, 3, 3) base_link orientation in map.
        velocity_map_mps: (N, 3) base_link velocity in map, m/s.
        accel_map_mps2: (N, 3) base_link acceleration in map (kinematic, no gravity), m/s^2.
        omega_base_radps: (N, 3) angular velocity in base_link, rad/s.
        alpha_base_radps2: (N, 3) angular acceleration in base_link, rad/s^2.
        euler_rpy_rad: (N, 3) roll, pitch, yaw (yaw unwrapped), rad.
    """

    t_s: FloatArray
    position_map_m: FloatArray
    R_map_base: FloatArray
    velocity_map_mps: FloatArray
    accel_map_mps2: FloatArray
    omega_base_radps: FloatArray
    alpha_base_radps2: FloatArray
    euler_rpy_rad: FloatArray

    def point_kinematics(self, offset_base_m: FloatArray
                         ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return position, velocity and acceleration in map (N, 3) of a body-fixed point.

        Args:
            offset_base_m: the point in base_link, m (an IMU's lever arm).
        """
        r = np.asarray(offset_base_m, dtype=float).reshape(3)
        w, a = self.omega_base_radps, self.alpha_base_radps2
        rb = np.broadcast_to(r, w.shape)
        # p = p_b + R r;  v = v_b + R (w x r);  a = a_b + R (alpha x r + w x (w x r)).
        pos = self.position_map_m + np.einsum("nij,j->ni", self.R_map_base, r)
        vel = self.velocity_map_mps + np.einsum("nij,nj->ni", self.R_map_base, np.cross(w, rb))
        acc_body = np.cross(a, rb) + np.cross(w, np.cross(w, rb))
        acc = self.accel_map_mps2 + np.einsum("nij,nj->ni", self.R_map_base, acc_body)
        return pos, vel, acc

    def specific_force(self, R_base_imu: FloatArray, offset_base_m: FloatArray) -> FloatArray:
        """Return the true specific force (N, 3) in an IMU frame, m/s^2.

        f = R_map_imu^T (a_map - g_map), g_map = (0, 0, -g): +g up when at rest.
        """
        _, _, acc = self.point_kinematics(offset_base_m)
        gravity = np.array([0.0, 0.0, -GRAVITY_MPS2])
        R_map_imu = np.einsum("nij,jk->nik", self.R_map_base, np.asarray(R_base_imu))
        return _apply_T(R_map_imu, acc - gravity)

    def angular_rate(self, R_base_imu: FloatArray) -> FloatArray:
        """Return the true angular rate (N, 3) in an IMU frame, rad/s (R_base_imu^T w)."""
        return self.omega_base_radps @ np.asarray(R_base_imu)


class MotionModel:
    """The continuous base_link trajectory: planar splines plus analytic bobbing."""

    def __init__(self, t_s: FloatArray, x_m: FloatArray, y_m: FloatArray,
                 heading_rad: FloatArray, bobbing: Bobbing | None) -> None:
        """Fit quintic splines through the planar samples.

        Args:
            t_s: (N,) strictly increasing sample times, s (N >= 6).
            x_m, y_m: (N,) base_link position in map, m.
            heading_rad: (N,) heading, rad (unwrapped here).
            bobbing: roll/pitch/heave, or None for a flat pool.

        Raises:
            ToolError: if the samples are too few, not finite, or not increasing in time.
        """
        t = np.asarray(t_s, dtype=float)
        if t.ndim != 1 or len(t) < 6 or np.any(np.diff(t) <= 0):
            raise ToolError("motion needs >= 6 strictly increasing sample times")
        planar = np.column_stack([x_m, y_m, np.unwrap(np.asarray(heading_rad, dtype=float))])
        if not np.all(np.isfinite(planar)):
            raise ToolError("planar simulation produced non-finite poses")
        self.t_start_s = float(t[0])
        self.t_end_s = float(t[-1])
        self._spline: BSpline = make_interp_spline(t, planar, k=5, axis=0)
        self._d1 = self._spline.derivative(1)
        self._d2 = self._spline.derivative(2)
        self.bobbing = bobbing

    def evaluate(self, t_s: FloatArray) -> BodyMotion:
        """Return the motion at times `t_s` (s, clamped to the simulated span)."""
        t = np.clip(np.asarray(t_s, dtype=float).reshape(-1), self.t_start_s, self.t_end_s)
        planar, d_planar, dd_planar = self._spline(t), self._d1(t), self._d2(t)
        n = len(t)
        if self.bobbing is not None:
            bob, d_bob, dd_bob = self.bobbing.evaluate(t)
        else:
            bob = d_bob = dd_bob = np.zeros((3, n))
        roll, pitch, heave = bob
        yaw = planar[:, 2]
        R = np.einsum("nij,njk,nkl->nil", _rot_z(yaw), _rot_y(pitch), _rot_x(roll))
        rates = np.vstack([d_bob[0], d_bob[1], d_planar[:, 2]])
        accels = np.vstack([dd_bob[0], dd_bob[1], dd_planar[:, 2]])
        omega, alpha = _angular_velocity_and_acceleration(roll, pitch, rates, accels)
        position = np.column_stack([planar[:, 0], planar[:, 1], heave])
        velocity = np.column_stack([d_planar[:, 0], d_planar[:, 1], d_bob[2]])
        accel = np.column_stack([dd_planar[:, 0], dd_planar[:, 1], dd_bob[2]])
        return BodyMotion(t, position, R, velocity, accel, omega, alpha,
                          np.column_stack([roll, pitch, yaw]))
