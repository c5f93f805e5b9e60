"""Holding the docked pose against a drift: dynamic holding by thrust vectoring (pure law).

Twin thrusters push only along the hull, and a hull at rest over ground in a current feels
the flow alone: statically the boat can hold only with its bow on the current's line
(weathervaning). Within the docked tolerance (the bow within a few degrees of the dock
axis) the lateral force must come from the thrust's own sideways share, F sin(delta) for a
bow `delta` off the axis, and that needs a surge force to tilt. So the law dithers the
surge (the dock point's reference moves `dither_m` back and forth, period `dither_period_s`)
and turns the bow with the planned force, so that F sin(delta) always points one way.

In the dock frame (t along the dock axis into the berth, l to its left):

    a_t = a_ref + 2 zeta wn_t (v_ref + sat(wn_t (p_ref - p_t) / 2 zeta) - v_t)  (along PD)
    f_l = m (-wn_l^2 e - 2 zeta wn_l e') - D_l(0)                     (lateral force wanted)
    F_p(t) = m a_ref(t) - D_t(v_ref(t))                                (planned surge force)
    delta(t) = f_l F_p(t) / <F_p^2>,  |delta| <= max_offset

so the mean lateral force <F sin delta> ~ f_l: the offset's sign follows the surge
force's (the weathervane's steady offset when the drift along the axis needs a steady
thrust, a flip per half period when the dither dominates). D is the drag on the
water-relative velocity (control.dynamics) with the drift estimate; the dither's size
grows with |f_l|, so a boat in still water sits still. The yaw reference's rate and
acceleration are returned for the heading loop's feedforward: the bow flips twice per
period, faster than a PD on the error alone follows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control.boat import BoatConfig
from control.motor import MotorSide, max_thrust_n
from tags.frames import wrap_angle

__all__ = ["HoldGains", "HoldInput", "HoldLimit", "hold_command", "hold_limit", "holdable"]


@dataclass(frozen=True)
class HoldGains:
    """Tuning of `hold_command` (development seeds < 1000 only).

    Attributes:
        enter_m: the hold starts when the dock point is this close along the axis, m.
        along_wn_radps, along_zeta: along-axis position loop.
        arrival_speed_mps: its largest closing speed in still water, m/s.
        arrival_per_drift, max_arrival_speed_mps: the closing speed's growth with the
            lateral drift beyond 5 mm/s (the observer's wave ripple) and its cap.
        lateral_wn_radps, lateral_zeta: lateral position loop.
        max_offset_rad: largest bow offset from the dock axis (inside the 5 deg docked
            tolerance), rad.
        dither_m: largest along-axis dither amplitude, m.
        dither_period_s: its period (the bow flips twice per period: yaw authority), s.
        dither_full_n: lateral force wanted for the full dither amplitude, N.
        dither_deadband_n: no dither below this steady lateral need, N.
        dither_deadband_m: nor for a lateral offset below this, m.
        dither_from_m: the dither grows from zero at this distance along the axis, m.
        max_force_n: surge force limit, N.
        heading_wn_radps: the yaw loop's natural frequency in the hold, rad/s.
        tilt_filter_tau_s: low-pass of the feedback force the tilt follows, s.
        tilt_floor_n: a force this small is not tilted at full offset (a boat at rest in
            still water would swing its bow on the estimate's noise), N.
    """

    enter_m: float = 0.25
    along_wn_radps: float = 1.0
    along_zeta: float = 1.0
    arrival_speed_mps: float = 0.04
    arrival_per_drift: float = 2.0
    max_arrival_speed_mps: float = 0.08
    lateral_wn_radps: float = 0.6
    lateral_zeta: float = 1.0
    max_offset_rad: float = math.radians(4.0)
    dither_m: float = 0.02
    dither_period_s: float = 2.0
    dither_full_n: float = 0.004
    dither_deadband_n: float = 0.0005
    dither_deadband_m: float = 0.015
    dither_from_m: float = 0.1
    max_force_n: float = 1.5
    heading_wn_radps: float = 2.5
    tilt_filter_tau_s: float = 0.5
    tilt_floor_n: float = 0.1


@dataclass(frozen=True)
class HoldInput:
    """The boat in the dock frame (t along the axis into the berth, l left of it).

    Attributes:
        along_m, lateral_m: base_link position from the dock point, m.
        along_mps, lateral_mps: velocity over ground, m/s.
        current_along_mps, current_lateral_mps: the drift estimate, m/s.
        t_s: time, s (phase of the dither).
        tilt_feedback_n: the feedback share of the surge force, low-passed by the caller,
            that the bow's tilt follows (None: this call's own), N.
    """

    along_m: float
    lateral_m: float
    along_mps: float
    lateral_mps: float
    current_along_mps: float
    current_lateral_mps: float
    t_s: float
    tilt_feedback_n: float | None = None


_GRID = 33


def _planned(state: HoldInput, amplitude_m: float, t_s: float, mass_kg: float,
             surge_drag_d1: float, gains: HoldGains) -> tuple[float, float, float, float]:
    """Return (p_ref m, v_ref m/s, a_ref m/s^2, planned surge force N) of the dither at t."""
    omega = 2 * math.pi / gains.dither_period_s
    phase = omega * t_s
    p_ref, v_ref = amplitude_m * math.sin(phase), amplitude_m * omega * math.cos(phase)
    a_ref = -amplitude_m * omega * omega * math.sin(phase)
    water = v_ref - state.current_along_mps
    return p_ref, v_ref, a_ref, mass_kg * a_ref + surge_drag_d1 * abs(water) * water


def hold_command(state: HoldInput, mass_kg: float, surge_drag_d1: float, sway_drag_d2: float,
                 gains: HoldGains) -> tuple[float, float, float, float, float]:
    """Return the hold's bow offset from the dock axis and surge force (module doc).

    Args:
        state: the boat and the drift in the dock frame.
        mass_kg: m; surge_drag_d1, sway_drag_d2: D1, D2 (boat.yaml).
        gains: the tuning.

    Returns:
        (offset rad, its rate rad/s, its acceleration rad/s^2, surge force N, the
        force's feedback share N for the caller's low-pass).
    """
    g = gains
    m = mass_kg
    wn_l, wn_t = g.lateral_wn_radps, g.along_wn_radps
    # The flow's lateral push on a hull along the axis: -D2 |w_l| w_l.
    w_l = state.lateral_mps - state.current_lateral_mps
    flow_l = -sway_drag_d2 * abs(w_l) * w_l
    lateral_n = m * (-wn_l * wn_l * state.lateral_m
                     - 2 * g.lateral_zeta * wn_l * state.lateral_mps) - flow_l
    # No dither on the way in: it would add its speed to the arrival's.
    closeness = max(0.0, 1.0 - abs(state.along_m) / g.dither_from_m)
    # Sized by the steady need (the drift's push and the offset), not the damping term:
    # an estimator's velocity noise would otherwise keep a still-water hold dithering.
    need_n = (sway_drag_d2 * state.current_lateral_mps ** 2 - g.dither_deadband_n
              + m * wn_l * wn_l * max(0.0, abs(state.lateral_m) - g.dither_deadband_m))
    amplitude = g.dither_m * closeness * min(1.0, max(0.0, need_n) / g.dither_full_n)
    omega = 2 * math.pi / g.dither_period_s
    p_ref, v_ref, a_ref, planned = _planned(state, amplitude, state.t_s, m, surge_drag_d1, g)
    # The PD as a velocity loop with its position term clipped: in from enter_m the
    # boat closes at no more than the arrival speed.
    # A cross drift pushes the boat toward a finger all the while it crawls in: come in
    # faster then (the arrival limit is 0.1 m/s).
    limit = min(g.max_arrival_speed_mps, g.arrival_speed_mps
                + g.arrival_per_drift * max(0.0, abs(state.current_lateral_mps) - 0.005))
    closing = wn_t / (2 * g.along_zeta) * (p_ref - state.along_m)
    closing = max(-limit, min(limit, closing))
    a_t = a_ref + 2 * g.along_zeta * wn_t * (v_ref + closing - state.along_mps)
    water_t = state.along_mps - state.current_along_mps
    force = m * a_t + surge_drag_d1 * abs(water_t) * water_t
    # The bow tilts with the planned dither force plus the feedback's low-pass: the
    # feedback itself carries the estimate's velocity noise, and a tilt that follows a
    # force's noisy sign makes a lateral force of random sign.
    feedback = force - planned
    tilt_feedback = feedback if state.tilt_feedback_n is None else state.tilt_feedback_n
    tilt_now = planned + tilt_feedback
    # <F^2> over a period: the steady part squared plus half the dither's squared; the
    # force now when it is larger (braking on the way in tilts like the dither does).
    steady = _planned(state, 0.0, 0.0, m, surge_drag_d1, g)[3] + tilt_feedback
    mean_square = max(tilt_now * tilt_now,
                      steady * steady + 0.5 * (m * amplitude * omega * omega) ** 2) \
        + g.tilt_floor_n ** 2
    offsets = []
    for dt_s in (-0.05, 0.0, 0.05):
        ahead = _planned(state, amplitude, state.t_s + dt_s, m, surge_drag_d1, g)[3] \
            + tilt_feedback
        # A soft clip: the bow's reference is swung twice a period and a hard clip's
        # corners would ask the yaw loop for torque spikes it does not have.
        offsets.append(g.max_offset_rad * math.tanh(lateral_n * ahead / mean_square
                                                    / g.max_offset_rad))
    offset = offsets[1]
    rate = (offsets[2] - offsets[0]) / 0.1
    accel = (offsets[2] - 2 * offsets[1] + offsets[0]) / 0.0025
    force /= math.cos(offset)
    return offset, rate, accel, max(-g.max_force_n, min(g.max_force_n, force)), feedback


@dataclass(frozen=True)
class HoldLimit:
    """What the boat's actuators allow a hold within the docked tolerance (`hold_limit`).

    Attributes:
        lateral_force_n: largest mean lateral force a dynamic hold can make, N.
        lateral_current_mps: the normal current whose drag D2 c^2 that force balances, m/s.
        period_s: the dither period that makes it, s.
        flip_s: time to swing the bow from -tol to +tol at full torque, s.
        force_n, torque_nm: the weaker direction's full surge force and yaw torque.
    """

    lateral_force_n: float
    lateral_current_mps: float
    period_s: float
    flip_s: float
    force_n: float
    torque_nm: float


def hold_limit(boat: BoatConfig, position_tol_m: float = 0.05,
               heading_tol_rad: float = math.radians(5.0)) -> HoldLimit:
    """Return the largest lateral drift a hold inside the docked tolerance can stand.

    A bang-bang dynamic hold, the most the thrusters can do within the tolerance: the surge
    force switches between +-F (the weaker direction's full thrust of the pair) every half
    period P/2, so the boat swings +-A = F P^2 / (32 m) along the axis (A <= the position
    tolerance), and the bow swings between +-tol so that F sin(tol) always points across
    the axis; each swing takes t_f = 2 sqrt(2 tol Izz / T_max) at the weaker full torque,
    and counting nothing while it swings the mean lateral force is

        f(P) = min(F, 32 m A / P^2) sin(tol) (1 - t_f / P),

    maximised over P. That balances the sway drag D2 c_n^2 of a normal current c_n. It is
    an estimate, not a proof: it ignores the yaw damping (small), the thrust lost to torque
    during a swing (it happens while F changes sign) and the lateral force the swing itself
    makes (not zero), and it assumes the state is known exactly.

    Args:
        boat: mass, inertia, drag, motors and thruster separation (boat.yaml).
        position_tol_m: the docked position tolerance, m.
        heading_tol_rad: the docked heading tolerance, rad.
    """
    left = max_thrust_n(boat.motor, MotorSide.LEFT)
    right = max_thrust_n(boat.motor, MotorSide.RIGHT)
    force = min(left[1] + right[1], -(left[0] + right[0]))
    # Torque at zero net force, each sense limited by one motor's reverse (control.allocation).
    torque = min(min(right[1], -left[0]), min(-right[0], left[1])) * boat.thruster_separation_m
    flip = 2.0 * math.sqrt(2.0 * heading_tol_rad * boat.izz_kgm2 / torque)
    best, best_period = 0.0, math.nan
    for period in np.linspace(flip, 10.0, 400)[1:]:
        swing_force = min(force, 32.0 * boat.mass_kg * position_tol_m / period ** 2)
        lateral = swing_force * math.sin(heading_tol_rad) * (1.0 - flip / period)
        if lateral > best:
            best, best_period = lateral, float(period)
    return HoldLimit(float(best), math.sqrt(best / boat.drag[1]), best_period, flip, force, torque)


def holdable(current_mps: tuple[float, float], limit: HoldLimit, dock_heading_rad: float,
             heading_tol_rad: float = math.radians(5.0)) -> bool:
    """Return True if a perfect controller could hold the berth in this drift (`hold_limit`).

    The bow may weathervane by up to the heading tolerance toward the current's line
    (either way along the axis: the thrust balances the drag along the hull), which leaves
    the normal current c_n = |c| sin(max(0, angle - tol)) for the dynamic hold to beat.
    """
    speed = math.hypot(*current_mps)
    angle = abs(float(wrap_angle(math.atan2(current_mps[1], current_mps[0]) - dock_heading_rad)))
    angle = min(angle, math.pi - angle)
    normal = speed * math.sin(max(0.0, angle - heading_tol_rad))
    return normal <= limit.lateral_current_mps
