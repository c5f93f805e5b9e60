"""The multiple-shooting output-error problem of system identification (see control.sysid).

The log's poses are cut into segments sharing their boundary poses; each segment starts
from its own free cg state and is simulated with the boat's model
(`control.dynamics.derivatives_batch`, RK4, commands held between their stamps) through
the motor curve with the gains free (`motor_basis`: thrust is linear in the gains). The
residuals are the predicted minus logged base_link poses over their standard deviations,
plus, between tied segments, the end state of one minus the start of the next over
`STATE_SIGMA`. The Jacobian is assembled blockwise from one batched simulation of every
perturbation, since each segment's initial state touches only its own residuals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from control.boat import BoatConfig, MotorModel
from control.dynamics import derivatives_batch
from control.errors import ControlError
from tags.frames import wrap_angle
from tags.types import FloatArray

__all__ = ["ALL_NAMES", "CURRENT_NAMES", "DRAG_NAMES", "MOTOR_NAMES", "STATE_SIGMA",
           "InputKind", "ShootingProblem", "SysidLog", "motor_basis", "shooting_bounds"]

DRAG_NAMES = ("D1", "D2", "D3", "D4", "D5")
MOTOR_NAMES = ("left_gain", "right_gain", "right_gain_low", "reverse_fraction")
CURRENT_NAMES = ("current_x_mps", "current_y_mps")
ALL_NAMES = DRAG_NAMES + MOTOR_NAMES + CURRENT_NAMES
STATE_SIGMA = np.array([0.01, 0.01, 0.01, 0.02, 0.02, 0.05])
"""Continuity tolerance per cg state component (m, m, rad, m/s, m/s, rad/s): the size of
the unmodelled push (waves, thrust noise) one segment boundary may absorb."""

_DIVERGED = 1.0e6


class InputKind(Enum):
    """What the log's left/right command columns hold."""

    THROTTLE = "throttle"
    """Throttles in [-1, 1]: the motor gains are identifiable."""
    THRUST = "thrust"
    """Thrusts in N: the motor curve is bypassed, only drag (and current) are fitted."""


@dataclass(frozen=True)
class SysidLog:
    """Poses and commands of one run (all times on one clock, seconds).

    Attributes:
        pose_t_s: (M,) stamps of the pose samples, increasing.
        x_m, y_m, psi_rad: (M,) base_link pose in map (heading CCW from +x).
        command_t_s: (K,) stamps of the commands, increasing; each holds until the next.
        left, right: (K,) the two commands (throttle or thrust, see `kind`).
        kind: what the commands are.
        battery_t0_s: battery running time at t = 0, s (the sag clock).
        breaks_t_s: stamps no segment may span (e.g. wall contacts), s.
    """

    pose_t_s: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    psi_rad: FloatArray
    command_t_s: FloatArray
    left: FloatArray
    right: FloatArray
    kind: InputKind = InputKind.THROTTLE
    battery_t0_s: float = 0.0
    breaks_t_s: FloatArray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class _Segments:
    """The log cut into shooting segments, padded to a common number of steps."""

    start_t_s: FloatArray          # (S,)
    steps: int
    sample_index: np.ndarray       # (S, P) pose indices, -1 = padding
    sample_frac: FloatArray        # (S, P) position of each sample on the step grid
    basis: FloatArray              # (S, steps, 5) motor basis (or thrusts) per step
    forward: np.ndarray            # (S, steps, 2) True where a command is >= 0
    end_step: np.ndarray           # (S,) grid index of each segment's last pose
    linked: np.ndarray             # (S - 1,) segment k's end is tied to segment k + 1


def motor_basis(motor: MotorModel, command_left: FloatArray, command_right: FloatArray,
                 elapsed_s: FloatArray) -> FloatArray:
    """Return per-sample thrust bases: thrust = sum gain_i * basis_i (reverse applied later).

    left = scale * left_gain * b_l;  right = scale * (right_gain_low * b_low + right_gain
    * b_high); with b = max(|thr| - dz, 0)/span split at the knee, as `control.motor`.
    """
    voltage = np.maximum(0.0, motor.nominal_voltage_v - motor.sag_v_per_min * elapsed_s / 60.0)
    scale = motor.max_thrust_n * (voltage / motor.nominal_voltage_v) ** 2
    dz, span, knee = motor.dead_zone, 1.0 - motor.dead_zone, motor.low_throttle
    mag_l = np.minimum(1.0, np.abs(command_left))
    mag_r = np.minimum(1.0, np.abs(command_right))
    b_left = np.where(mag_l > dz, (mag_l - dz) / span, 0.0)
    b_low = np.where(mag_r > dz, (np.minimum(mag_r, knee) - dz) / span, 0.0)
    b_high = np.where(mag_r > dz, np.maximum(0.0, mag_r - knee) / span, 0.0)
    zeros = np.zeros_like(b_left)
    return np.stack([scale * b_left, scale * b_high, scale * b_low, zeros, zeros], axis=-1)


def shooting_bounds(log: SysidLog, segment_s: float) -> tuple[list[tuple[int, int]], list[bool]]:
    """Return segments as (first, last) pose index and whether each links to the next.

    Consecutive segments share their boundary pose and are tied by continuity; a wall
    contact (`breaks_t_s`) or a gap in the poses ends a segment without a tie.
    """
    t = log.pose_t_s
    breaks = np.sort(log.breaks_t_s)
    gap_s = max(1.0, 5.0 * float(np.median(np.diff(t))))
    bounds: list[tuple[int, int]] = []
    start = 0
    for i in range(1, len(t)):
        hard = bool(np.any((breaks > t[i - 1]) & (breaks <= t[i]))) or t[i] - t[i - 1] > gap_s
        if hard:
            if i - 1 - start >= 3:
                bounds.append((start, i - 1))
            start = i
        elif t[i] - t[start] >= segment_s - 1e-9:
            bounds.append((start, i))
            start = i
    if len(t) - 1 - start >= 3:
        bounds.append((start, len(t) - 1))
    elif bounds and bounds[-1][1] == start:
        bounds[-1] = (bounds[-1][0], len(t) - 1)   # a short tail joins the last segment
    linked = [bounds[k + 1][0] == bounds[k][1] for k in range(len(bounds) - 1)]
    return bounds, linked


def _cut(log: SysidLog, boat: BoatConfig, segment_s: float, dt_s: float) -> _Segments:
    """Cut the log into segments of about `segment_s` and tabulate their inputs."""
    t = log.pose_t_s
    bounds, linked = shooting_bounds(log, segment_s)
    if not bounds:
        raise ControlError("the log has no stretch of 4 or more poses to fit")
    dt = dt_s
    steps = max(math.ceil((t[stop] - t[start]) / dt - 1e-9) for start, stop in bounds) + 1
    width = max(stop - start + 1 for start, stop in bounds)
    count = len(bounds)
    sample_index = -np.ones((count, width), dtype=int)
    sample_frac = np.zeros((count, width))
    grid = np.zeros((count, steps))
    end_step = np.zeros(count, dtype=int)
    for k, (start, stop) in enumerate(bounds):
        n = stop - start + 1
        sample_index[k, :n] = np.arange(start, stop + 1)
        sample_frac[k, :n] = (t[start:stop + 1] - t[start]) / dt
        grid[k] = t[start] + dt * np.arange(steps)
        end_step[k] = math.ceil(sample_frac[k, n - 1] - 1e-9)
    # Zero-order hold: the command in force at each step's start.
    idx = np.clip(np.searchsorted(log.command_t_s, grid + 1e-9, side="right") - 1, 0,
                  len(log.command_t_s) - 1)
    left, right = log.left[idx], log.right[idx]
    if log.kind is InputKind.THROTTLE:
        basis = motor_basis(boat.motor, left, right, grid + log.battery_t0_s)
    else:
        zeros = np.zeros_like(left)
        basis = np.stack([left, right, zeros, zeros, zeros], axis=-1)
    forward = np.stack([left >= 0, right >= 0], axis=-1)
    return _Segments(np.array([t[s] for s, _ in bounds]), steps, sample_index, sample_frac,
                     basis, forward, end_step, np.array(linked, dtype=bool))


class ShootingProblem:
    """Residuals and Jacobian of the multiple-shooting fit (free globals, then states)."""

    def __init__(self, log: SysidLog, boat: BoatConfig, free: tuple[str, ...],
                 initial: dict[str, float], segment_s: float, dt_s: float,
                 pose_sigma_m: float, heading_sigma_rad: float) -> None:
        """Cut the log and hold the fixed parameters.

        Args:
            log: poses and commands.
            boat: fixed mass, inertia, cg offset, thruster separation and motor shape.
            free: names of the fitted global parameters, in vector order.
            initial: every parameter by name (the free ones' values are overridden).
            segment_s, dt_s: segment length and integration step, s.
            pose_sigma_m, heading_sigma_rad: pose noise weighting the residuals.
        """
        self.log, self.boat, self.free, self.dt_s = log, boat, free, dt_s
        self.fixed = dict(initial)
        self.seg = _cut(log, boat, segment_s, dt_s)
        self.n_seg = len(self.seg.start_t_s)
        valid = self.seg.sample_index >= 0
        self.valid = valid
        idx = np.where(valid, self.seg.sample_index, 0)
        self.meas = np.stack([log.x_m[idx], log.y_m[idx], log.psi_rad[idx]], axis=-1)
        self.sigma = np.array([pose_sigma_m, pose_sigma_m, heading_sigma_rad])
        self.offset = np.asarray(boat.cg_offset_m[:2], dtype=float)

    def globals_of(self, theta: FloatArray) -> dict[str, float]:
        params = dict(self.fixed)
        params.update(zip(self.free, (float(v) for v in theta), strict=True))
        return params

    def initial_states(self) -> FloatArray:
        """Return each segment's cg state guessed from the poses (finite differences)."""
        log, t = self.log, self.log.pose_t_s
        psi = np.unwrap(log.psi_rad)
        vx, vy, r = (np.gradient(a, t) for a in (log.x_m, log.y_m, psi))
        states = []
        for k in range(self.n_seg):
            i = int(self.seg.sample_index[k, 0])
            c, s = math.cos(psi[i]), math.sin(psi[i])
            u, v = c * vx[i] + s * vy[i], -s * vx[i] + c * vy[i]
            ox, oy = self.offset
            # base_to_cg: p_cg = p_base + R o, v_cg = (u - r oy, v + r ox).
            states.append([log.x_m[i] + c * ox - s * oy, log.y_m[i] + s * ox + c * oy,
                           psi[i], u - r[i] * oy, v + r[i] * ox, r[i]])
        return np.array(states)

    def simulate(self, params: list[dict[str, float]], states: FloatArray
                 ) -> tuple[FloatArray, FloatArray]:
        """Simulate every segment under each parameter set.

        Args:
            params: V parameter dicts.
            states: (V, S, 6) initial cg states.

        Returns:
            (V, S, P, 3) predicted base poses at the samples, (V, S, 6) end states.
        """
        seg, boat, dt = self.seg, self.boat, self.dt_s
        n_var = len(params)
        drag = np.array([[p[n] for n in DRAG_NAMES] for p in params])
        current = np.array([[p["current_x_mps"], p["current_y_mps"]] for p in params])
        if self.log.kind is InputKind.THROTTLE:
            gains = np.array([[p["left_gain"], p["right_gain"], p["right_gain_low"], 0, 0]
                              for p in params])
            reverse = np.array([p["reverse_fraction"] for p in params])
        else:
            gains = np.tile([1.0, 0.0, 0.0, 0.0, 0.0], (n_var, 1))
            reverse = np.ones(n_var)
        # (V, S, steps) thrusts: left from basis 0; right from 1, 2 (or thrust column 1).
        left = np.einsum("sk,v->vsk", seg.basis[..., 0], gains[:, 0])
        if self.log.kind is InputKind.THROTTLE:
            right = (np.einsum("sk,v->vsk", seg.basis[..., 1], gains[:, 1])
                     + np.einsum("sk,v->vsk", seg.basis[..., 2], gains[:, 2]))
            sign_l = np.where(seg.forward[..., 0], 1.0, -reverse[:, None, None])
            sign_r = np.where(seg.forward[..., 1], 1.0, -reverse[:, None, None])
            left, right = left * sign_l, right * sign_r
        else:
            right = np.broadcast_to(seg.basis[..., 1], left.shape)
        force = (left + right).reshape(n_var * self.n_seg, seg.steps)
        torque = (0.5 * (right - left) * boat.thruster_separation_m).reshape(force.shape)
        drag_rows = np.repeat(drag, self.n_seg, axis=0)
        current_rows = np.repeat(current, self.n_seg, axis=0)
        x = states.reshape(-1, 6).copy()
        path = np.empty((seg.steps, *x.shape))
        path[0] = x
        tau = np.zeros((len(x), 3))
        m, izz = boat.mass_kg, boat.izz_kgm2
        for k in range(seg.steps - 1):
            tau[:, 0], tau[:, 2] = force[:, k], torque[:, k]
            k1 = derivatives_batch(x, tau, m, izz, drag_rows, current_rows)
            k2 = derivatives_batch(x + 0.5 * dt * k1, tau, m, izz, drag_rows, current_rows)
            k3 = derivatives_batch(x + 0.5 * dt * k2, tau, m, izz, drag_rows, current_rows)
            k4 = derivatives_batch(x + dt * k3, tau, m, izz, drag_rows, current_rows)
            x = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            path[k + 1] = x
        path = path.reshape(seg.steps, n_var, self.n_seg, 6)
        # Linear interpolation of the step grid at the sample stamps.
        lo = np.clip(np.floor(seg.sample_frac).astype(int), 0, seg.steps - 2)
        w = (seg.sample_frac - lo)[None, :, :, None]
        seg_idx = np.arange(self.n_seg)[:, None]
        a = path[lo, :, seg_idx, :]          # (S, P, V, 6)
        b = path[lo + 1, :, seg_idx, :]
        at = np.moveaxis(a, 2, 0) * (1 - w) + np.moveaxis(b, 2, 0) * w   # (V, S, P, 6)
        c, s = np.cos(at[..., 2]), np.sin(at[..., 2])
        ox, oy = self.offset
        # cg_to_base: p_base = p_cg - R o.
        poses = np.stack([at[..., 0] - (c * ox - s * oy), at[..., 1] - (s * ox + c * oy),
                          at[..., 2]], axis=-1)
        end = path[seg.end_step, :, np.arange(self.n_seg), :]      # (S, V, 6)
        return poses, np.moveaxis(end, 1, 0)

    def pose_residuals(self, poses: FloatArray) -> FloatArray:
        diff = poses - self.meas[None]
        diff[..., 2] = np.asarray(wrap_angle(diff[..., 2]))
        out: FloatArray = np.where(self.valid[None, ..., None], diff / self.sigma, 0.0)
        return out

    def _continuity(self, end: FloatArray, states: FloatArray) -> FloatArray:
        """Return (n_links, 6) whitened end-minus-next-start gaps of the tied segments."""
        gap = end[:-1][self.seg.linked] - states[1:][self.seg.linked]
        gap[:, 2] = np.asarray(wrap_angle(gap[:, 2]))
        out: FloatArray = gap / STATE_SIGMA
        return out

    def split(self, z: FloatArray) -> tuple[FloatArray, FloatArray]:
        n = len(self.free)
        return z[:n], z[n:].reshape(self.n_seg, 6)

    def residuals(self, z: FloatArray) -> FloatArray:
        theta, states = self.split(z)
        with np.errstate(over="ignore", invalid="ignore"):
            poses, end = self.simulate([self.globals_of(theta)], states[None])
        pose_res = self.pose_residuals(poses)[0][self.valid]
        cont = self._continuity(end[0], states)
        out = np.concatenate([pose_res.ravel(), cont.ravel()])
        # A trial step that makes a segment diverge gets a large, finite cost so the
        # optimiser shrinks its step instead of stopping on NaN.
        return np.nan_to_num(out, nan=_DIVERGED, posinf=_DIVERGED, neginf=-_DIVERGED)

    def jacobian(self, z: FloatArray) -> FloatArray:
        theta, states = self.split(z)
        n_g = len(theta)
        step_g = 1e-6 * np.maximum(1.0, np.abs(theta))
        step_s = 1e-6
        params = [self.globals_of(theta)]
        stacked = [states]
        for j in range(n_g):
            bumped = theta.copy()
            bumped[j] += step_g[j]
            params.append(self.globals_of(bumped))
            stacked.append(states)
        base = self.globals_of(theta)
        for i in range(6):
            params.append(base)
            moved = states.copy()
            moved[:, i] += step_s
            stacked.append(moved)
        with np.errstate(over="ignore", invalid="ignore"):
            poses, end = self.simulate(params, np.array(stacked))
        pose_res = self.pose_residuals(poses)       # (V, S, P, 3)
        d_pose = (pose_res[1:] - pose_res[0]) / np.concatenate(
            [step_g, np.full(6, step_s)])[:, None, None, None]
        d_end = (end[1:] - end[0]) / np.concatenate([step_g, np.full(6, step_s)])[:, None, None]
        n_pose = int(self.valid.sum()) * 3
        links = np.flatnonzero(self.seg.linked)
        n_cont = len(links) * 6
        jac = np.zeros((n_pose + n_cont, n_g + 6 * self.n_seg))
        # Pose rows, segment by segment in the order residuals() ravels them.
        row = 0
        for k in range(self.n_seg):
            count = int(self.valid[k].sum()) * 3
            block = d_pose[:, k][:, self.valid[k]].reshape(n_g + 6, count).T
            jac[row:row + count, :n_g] = block[:, :n_g]
            jac[row:row + count, n_g + 6 * k:n_g + 6 * k + 6] = block[:, n_g:]
            row += count
        for j, k in enumerate(int(link) for link in links):
            rows = slice(n_pose + 6 * j, n_pose + 6 * j + 6)
            jac[rows, :n_g] = (d_end[:n_g, k] / STATE_SIGMA).T
            jac[rows, n_g + 6 * k:n_g + 6 * k + 6] = (d_end[n_g:, k] / STATE_SIGMA).T
            jac[rows, n_g + 6 * (k + 1):n_g + 6 * (k + 2)] = -np.diag(1.0 / STATE_SIGMA)
        return np.nan_to_num(jac, nan=0.0, posinf=0.0, neginf=0.0)
