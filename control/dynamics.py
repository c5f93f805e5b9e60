"""The thesis's 3-DOF boat model, written in berth's FLU body frame (functional core).

The thesis ("Dynamics Modelling") writes, with q = (u, v, r) in its body frame `cg_ned`
(x forward, y right, z down) and the pose (x, y, theta) in map:

    M q' + (C_rb(q) + D(q)) q = tau,          [x', y', theta']^T = J(theta) q
    M = diag(m, m, Izz)
    C_rb = [[0, 0, -m v], [0, 0, m u], [m v, -m u, 0]]
    D    = [[D1|u|, 0, 0], [0, D2|v|, D3|v|], [0, D4|r|, D5|r|]]
    J    = [[cos t, sin t, 0], [sin t, -cos t, 0], [0, 0, -1]]     (tags.frames.thesis_J)

Mapping to FLU (x forward, y left, z up, heading CCW): v_flu = -v_ned, r_flu = -r_ned,
T_flu = -T_ned, u and F unchanged (`tags.frames.ned_body_to_flu`). Then J(theta) becomes
the ordinary planar rotation R(theta) and theta is the CCW map heading psi. Every term of
C_rb q and D q is odd in (v, r) jointly in the v and r rows and even in the u row, so the
equations keep *exactly the same form and the same D1..D5 signs* in FLU:

    m u' =  F     + m v r     - D1|u| u
    m v' =        - m u r     - D2|v| v - D3|v| r
    I r' =  T                 - D4|r| v - D5|r| r

tests/control/test_dynamics.py integrates the thesis's NED equations literally next to
these and checks the map trajectories agree.

State convention: the model holds at the centre of gravity (M is diagonal there), so the
state6 these functions take is the *cg* pose in map and the cg's body velocities
(x_m, y_m, psi_rad, u_mps, v_mps, r_radps). `cg_to_base` / `base_to_cg` convert to and
from base_link (boat.yaml `cg_offset`: the cg in base_link). Drag acts on the velocity
relative to the water: a uniform current (map frame, m/s) models the wind drift of up to
0.2 m/s the thesis saw when the thrusters were off.

Thrust allocation (thesis): F_left = F/2 + T_ned/d_sep, F_right = F/2 - T_ned/d_sep; in FLU
(T = -T_ned, CCW positive) that is F_left = F/2 - T/d_sep, F_right = F/2 + T/d_sep.
"""

from __future__ import annotations

import math

import numpy as np

from control.boat import BoatConfig
from control.errors import ControlError
from tags.types import FloatArray

__all__ = [
    "allocate_thrust",
    "base_to_cg",
    "cg_to_base",
    "derivatives",
    "derivatives_batch",
    "steady_forward_speed_mps",
    "step",
    "thrusts_to_wrench",
]


def _floats(values: FloatArray | tuple[float, ...]) -> list[float]:
    """Python floats of a small vector (the simulator's inner loop: ndarray.tolist is the
    cheapest unpacking, and gives the same values as float() element by element)."""
    if isinstance(values, np.ndarray):
        out: list[float] = values.tolist()
        return out
    return [float(value) for value in values]


def derivatives(state6: FloatArray, tau3: FloatArray, boat: BoatConfig,
                current_mps: tuple[float, float] | FloatArray = (0.0, 0.0)) -> FloatArray:
    """Return d/dt of the cg state under a body wrench.

    Args:
        state6: (x_m, y_m, psi_rad, u_mps, v_mps, r_radps) of the cg: pose in map, body
            velocities over ground in FLU.
        tau3: (F_x N, F_y N, T_z N m) in FLU at the cg (the thesis uses F_y = 0).
        boat: mass, inertia and drag.
        current_mps: water velocity in map (x, y), m/s.

    Returns:
        (x', y', psi', u', v', r'): map velocity, yaw rate and the time derivatives of
        the body velocity components (m/s, rad/s, m/s^2, rad/s^2).
    """
    return np.array(_derivatives(_floats(state6), _floats(tau3), boat,
                                 float(current_mps[0]), float(current_mps[1])))


def _derivatives(state6: list[float], tau3: list[float], boat: BoatConfig,
                 current_x: float, current_y: float) -> list[float]:
    """`derivatives` on Python floats (RK4's inner call; small numpy arrays cost more)."""
    _, _, psi, u, v, r = state6
    force_x, force_y, torque_z = tau3
    m, izz = boat.mass_kg, boat.izz_kgm2
    d1, d2, d3, d4, d5 = boat.drag
    c, s = math.cos(psi), math.sin(psi)
    # Drag sees the velocity through the water: body velocity minus the current in body.
    ur = u - (c * current_x + s * current_y)
    vr = v - (-s * current_x + c * current_y)
    # M q' = tau - C_rb(q) q - D(q_r) q_r  (rows as in the module docstring).
    du = (force_x + m * v * r - d1 * abs(ur) * ur) / m
    dv = (force_y - m * u * r - d2 * abs(vr) * vr - d3 * abs(vr) * r) / m
    dr = (torque_z - d4 * abs(r) * vr - d5 * abs(r) * r) / izz
    # [x', y'] = R(psi) [u, v]: the thesis's J(theta) after the NED -> FLU sign map.
    return [c * u - s * v, s * u + c * v, r, du, dv, dr]


def derivatives_batch(states6: FloatArray, tau3: FloatArray, mass_kg: float, izz_kgm2: float,
                      drag5: FloatArray, current_mps: FloatArray) -> FloatArray:
    """Return d/dt of many cg states at once (`derivatives`, row-wise, drag per row).

    System identification simulates many segments under many trial drag vectors in one
    call; the equations are those of `derivatives` (tests check they agree).

    Args:
        states6: (N, 6) cg states (x_m, y_m, psi_rad, u_mps, v_mps, r_radps).
        tau3: (N, 3) FLU wrenches (F_x N, F_y N, T_z N m).
        mass_kg, izz_kgm2: rigid-body mass and yaw inertia.
        drag5: (N, 5) or (5,) D1..D5.
        current_mps: (N, 2) or (2,) water velocity in map, m/s.

    Returns:
        (N, 6) derivatives, as `derivatives` returns them.
    """
    psi, u, v, r = states6[:, 2], states6[:, 3], states6[:, 4], states6[:, 5]
    drag = np.broadcast_to(drag5, (len(states6), 5))
    current = np.broadcast_to(current_mps, (len(states6), 2))
    c, s = np.cos(psi), np.sin(psi)
    ur = u - (c * current[:, 0] + s * current[:, 1])
    vr = v - (-s * current[:, 0] + c * current[:, 1])
    du = (tau3[:, 0] + mass_kg * v * r - drag[:, 0] * np.abs(ur) * ur) / mass_kg
    dv = (tau3[:, 1] - mass_kg * u * r - drag[:, 1] * np.abs(vr) * vr
          - drag[:, 2] * np.abs(vr) * r) / mass_kg
    dr = (tau3[:, 2] - drag[:, 3] * np.abs(r) * vr - drag[:, 4] * np.abs(r) * r) / izz_kgm2
    out: FloatArray = np.column_stack([c * u - s * v, s * u + c * v, r, du, dv, dr])
    return out


def step(state6: FloatArray, tau3: FloatArray, boat: BoatConfig, dt_s: float,
         current_mps: tuple[float, float] | FloatArray = (0.0, 0.0)) -> FloatArray:
    """Advance the cg state by one RK4 step with the wrench held constant.

    Args:
        state6: cg state (see `derivatives`).
        tau3: (F_x N, F_y N, T_z N m) in FLU, held over the step.
        boat: the boat.
        dt_s: step, s (> 0).
        current_mps: water velocity in map, m/s.

    Returns:
        The state after `dt_s`; heading left unwrapped (continuous).

    Raises:
        ControlError: if `dt_s` is not a positive finite number.
    """
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ControlError(f"time step must be > 0 s, got {dt_s}")
    # On Python floats, in the order numpy would evaluate the vector expressions, so the
    # result is bit-identical to the array form and several times cheaper for 6 elements.
    x = _floats(state6)
    tau = _floats(tau3)
    cx, cy = float(current_mps[0]), float(current_mps[1])
    half = 0.5 * dt_s
    k1 = _derivatives(x, tau, boat, cx, cy)
    k2 = _derivatives([a + half * b for a, b in zip(x, k1)], tau, boat, cx, cy)
    k3 = _derivatives([a + half * b for a, b in zip(x, k2)], tau, boat, cx, cy)
    k4 = _derivatives([a + dt_s * b for a, b in zip(x, k3)], tau, boat, cx, cy)
    sixth = dt_s / 6.0
    out: FloatArray = np.array([a + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                                for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)])
    return out


def cg_to_base(state6_cg: FloatArray, boat: BoatConfig) -> FloatArray:
    """Return the base_link state (pose in map, FLU body velocities) of a cg state.

    Args:
        state6_cg: (x, y, psi, u, v, r) of the cg.
        boat: supplies `cg_offset_m` (the cg in base_link; only x, y matter in the plane).

    Returns:
        (x, y, psi, u, v, r) of base_link.
    """
    x, y, psi, u, v, r = _floats(state6_cg)
    ox, oy = float(boat.cg_offset_m[0]), float(boat.cg_offset_m[1])
    c, s = math.cos(psi), math.sin(psi)
    # p_base = p_cg + R(psi) (-o);  v_base = v_cg + omega x (-o) = (u + r oy, v - r ox).
    return np.array([x - (c * ox - s * oy), y - (s * ox + c * oy), psi,
                     u + r * oy, v - r * ox, r])


def base_to_cg(state6_base: FloatArray, boat: BoatConfig) -> FloatArray:
    """Return the cg state of a base_link state (inverse of `cg_to_base`)."""
    x, y, psi, u, v, r = _floats(state6_base)
    ox, oy = float(boat.cg_offset_m[0]), float(boat.cg_offset_m[1])
    c, s = math.cos(psi), math.sin(psi)
    return np.array([x + (c * ox - s * oy), y + (s * ox + c * oy), psi,
                     u - r * oy, v + r * ox, r])


def allocate_thrust(force_n: float, torque_nm: float, boat: BoatConfig,
                    left_limits_n: tuple[float, float] = (-math.inf, math.inf),
                    right_limits_n: tuple[float, float] = (-math.inf, math.inf),
                    ) -> tuple[float, float]:
    """Split a surge force and a CCW yaw torque over the two thrusters, with saturation.

    F_left = F/2 - T/d_sep, F_right = F/2 + T/d_sep (the thesis's allocation with its
    clockwise T_ned = -T). When a motor saturates, torque has priority: the thrust
    difference is kept (clipped only to what the pair can make at all) and the common
    part F/2 is moved into the feasible range, because heading control is what keeps the
    boat on the path; losing surge only slows it down.

    Args:
        force_n: wanted surge force F, N.
        torque_nm: wanted yaw torque T (CCW, FLU), N m.
        boat: supplies `thruster_separation_m`.
        left_limits_n, right_limits_n: (min, max) thrust of each motor, N.

    Returns:
        (F_left N, F_right N).
    """
    d_sep = boat.thruster_separation_m
    lo_l, hi_l = left_limits_n
    lo_r, hi_r = right_limits_n
    common, half_diff = 0.5 * force_n, torque_nm / d_sep
    # Feasible half difference: some common part must fit both motors' ranges.
    half_diff = min(max(half_diff, 0.5 * (lo_r - hi_l)), 0.5 * (hi_r - lo_l))
    common_lo = max(lo_l + half_diff, lo_r - half_diff)
    common_hi = min(hi_l + half_diff, hi_r - half_diff)
    common = min(max(common, common_lo), common_hi)
    return common - half_diff, common + half_diff


def thrusts_to_wrench(left_n: float, right_n: float, boat: BoatConfig) -> FloatArray:
    """Return the FLU wrench (F_x, 0, T_z) of two thruster forces (inverse allocation)."""
    # F = F_l + F_r; T = (F_r - F_l) d_sep / 2 (thrusters at +-d_sep/2 from the centreline).
    return np.array([left_n + right_n, 0.0,
                     0.5 * (right_n - left_n) * boat.thruster_separation_m])


def steady_forward_speed_mps(force_n: float, boat: BoatConfig) -> float:
    """Return the straight-line terminal speed under a constant surge force, m/s.

    F = D1 |u| u at equilibrium, so u = sign(F) sqrt(|F| / D1).
    """
    d1 = boat.drag[0]
    return math.copysign(math.sqrt(abs(force_n) / d1), force_n)
