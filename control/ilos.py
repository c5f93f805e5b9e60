"""A docking controller built for the real actuators: integral LOS guidance, a slow arrival.

The thesis's path-following law (control/controllers.py) asks for far more torque than
the two motors have (K2 = 20 N m/rad on a boat whose motors make ~0.2 N m), turns the
yaw-rate noise of an estimate into torque through K3, and has no notion of stopping or of
a current. This controller keeps the same inputs (a base_link PlanarState in map and a
`planning.path.Path`) and the same output (F N, T N m), and adds:

- integral line-of-sight guidance (Borhaug, Pavlov & Pettersen 2008): the heading
  reference is psi_path - atan((e + sigma e_i) / Delta), e the signed cross-track error;
  e_i integrates Delta e / ((e + sigma e_i)^2 + Delta^2), which settles at the crab
  angle a steady current needs and winds up at a bounded rate (anti-windup by form,
  plus a clamp);
- a speed profile that never asks for more than the stopping distance allows and
  arrives at `arrival_speed_mps` (<= 0.05 m/s) for the last `arrival_m` of the path;
  surge goes to zero while the heading error is large (the boat turns on the spot);
- drift compensation twice over: the measured sideslip atan2(v, u) is subtracted from
  the heading reference (the course is steered), and ILOS integrates what remains;
- terminal heading alignment: in the last `terminal_m` the boat aims straight at the
  end point (little turning, so little sway skid), never more than 10 deg off the axis,
  and holds the axis heading over the last centimetres; a boat too far off the axis
  close to the slot goes around (backs out and comes in again);
- a heading PD law in units of the boat (Izz wn^2, 2 zeta wn Izz) on a *low-pass
  filtered* yaw rate, so estimator noise is not differentiated into torque;
- surge: quadratic-drag feedforward D1 |u_r| u_r plus PI on speed, the integral frozen
  while the request is saturated (conditional integration), which holds the boat in
  the berth against a current along the dock axis;
- an estimate-health gate: `Health.LOST` holds (zero surge request, heading kept),
  `Health.DEGRADED` (large covariance) halves the speed, and a lost estimate for longer
  than `back_off_after_s` backs slowly away from the dock along the path tangent to
  bring the wide tags back into view.

The controller has state (filters, integrals), so build one per run (`reset` clears it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from control.boat import BoatConfig
from control.state import PlanarState
from planning.path import Path
from tags.frames import wrap_angle
from tags.types import StateEstimate

__all__ = ["Health", "IlosController", "IlosGains", "estimate_health"]


class Health(Enum):
    """How much the controller may trust the estimate it is given."""

    OK = "ok"
    DEGRADED = "degraded"
    LOST = "lost"


def estimate_health(estimate: StateEstimate, degraded_sigma_m: float = 0.05) -> Health:
    """Classify an estimate: LOST if flagged lost or non-finite, DEGRADED if sigma_xy large.

    Args:
        estimate: the estimator's output.
        degraded_sigma_m: a horizontal position sigma above this is DEGRADED, m.
    """
    t = np.asarray(estimate.T_map_base.translation(), dtype=float)
    if estimate.lost or not np.all(np.isfinite(t)):
        return Health.LOST
    cov = np.asarray(estimate.covariance, dtype=float)
    if cov.shape == (6, 6) and np.all(np.isfinite(cov[3:5, 3:5])):
        sigma_xy = math.sqrt(max(0.0, float(cov[3, 3] + cov[4, 4])))
        if sigma_xy > degraded_sigma_m:
            return Health.DEGRADED
    return Health.OK


@dataclass(frozen=True)
class IlosGains:
    """Tuning of `IlosController` (tuned on development seeds < 1000 only).

    Attributes:
        lookahead_m: Delta of the LOS law, m.
        terminal_lookahead_m: Delta in the last `terminal_m`, m (aligns with the axis).
        terminal_m: length of the terminal alignment phase, m.
        terminal_max_angle_rad: largest heading offset from the axis in that phase, rad.
        final_align_m: the last metres steer the axis heading itself, m.
        sigma: integral gain of ILOS (dimensionless).
        integral_limit_m: clamp on e_i, m.
        integral_band_m: e_i integrates only while |e| is below this, m.
        heading_wn_radps, heading_zeta: natural frequency and damping of the heading loop.
        rate_filter_tau_s: time constant of the yaw-rate low-pass, s.
        cruise_speed_mps: speed far from the dock, m/s.
        arrival_speed_mps: speed over the last `arrival_m`, m/s.
        arrival_m: length of the slow final approach, m.
        decel_mps2: deceleration the speed profile plans with, m/s^2.
        turn_in_place_rad: above this heading error the surge reference is zero.
        speed_kp: proportional surge gain, N s/m.
        speed_ki: integral surge gain, N/m.
        speed_integral_limit_n: clamp on the surge integral's force, N.
        max_force_n, max_torque_nm: the requests' limits (the allocator limits again).
        back_off_after_s: lost for longer than this: back away, s.
        back_off_speed_mps: speed while backing off (lost, or going around), m/s.
        slip_min_speed_mps: below this surge speed the sideslip is not trusted, m/s.
        slip_tau_s: low-pass time constant of the sideslip (turning slip is transient), s.
        max_slip_rad: clamp on the sideslip the course correction uses, rad (0: off;
            on development seeds the turning slip fed back into the turn and oscillated).
        go_around_m, go_around_offset_m: closer than go_around_m to the end and further
            than go_around_offset_m off the path: back out (m, m).
        go_around_until_m: ... until this far from the end, m.
        go_around_min_m: closer than this the boat is in the slot: hold, never go around.
    """

    lookahead_m: float = 0.35
    terminal_lookahead_m: float = 0.4
    terminal_m: float = 0.6
    terminal_max_angle_rad: float = math.radians(10.0)
    final_align_m: float = 0.06
    sigma: float = 0.1
    integral_limit_m: float = 0.3
    integral_band_m: float = 0.06
    heading_wn_radps: float = 2.5
    heading_zeta: float = 0.9
    rate_filter_tau_s: float = 0.08
    cruise_speed_mps: float = 0.15
    arrival_speed_mps: float = 0.05
    arrival_m: float = 0.2
    decel_mps2: float = 0.06
    turn_in_place_rad: float = math.radians(50.0)
    speed_kp: float = 4.0
    speed_ki: float = 1.5
    speed_integral_limit_n: float = 0.4
    max_force_n: float = 2.5
    max_torque_nm: float = 0.25
    back_off_after_s: float = 3.0
    back_off_speed_mps: float = 0.05
    slip_min_speed_mps: float = 0.08
    slip_tau_s: float = 0.3
    max_slip_rad: float = 0.0
    go_around_m: float = 0.35
    go_around_offset_m: float = 0.04
    go_around_until_m: float = 1.2
    go_around_min_m: float = 0.12


@dataclass
class IlosController:
    """Integral line-of-sight path following with a slow arrival (see the module doc).

    Attributes:
        gains: the tuning.
        mass_kg, izz_kgm2, surge_drag_d1: the boat's inertia and surge drag (boat.yaml).
        period_s: the step assumed when `compute` is called without a time.
    """

    gains: IlosGains = field(default_factory=IlosGains)
    mass_kg: float = 2.2
    izz_kgm2: float = 0.0978
    surge_drag_d1: float = 4.17
    period_s: float = 0.05
    name: str = "ilos"
    _t_s: float | None = field(default=None, init=False, repr=False)
    _e_int_m: float = field(default=0.0, init=False, repr=False)
    _r_filt: float = field(default=0.0, init=False, repr=False)
    _u_int_n: float = field(default=0.0, init=False, repr=False)
    _lost_since_s: float | None = field(default=None, init=False, repr=False)
    _last_heading_ref: float | None = field(default=None, init=False, repr=False)
    debug: tuple[float, ...] = field(default=(), init=False, repr=False)
    _slip: float = field(default=0.0, init=False, repr=False)
    _backing: bool = field(default=False, init=False, repr=False)

    @property
    def gains_tuple(self) -> tuple[float, ...]:
        """(lookahead, sigma, wn, zeta) for logs."""
        g = self.gains
        return g.lookahead_m, g.sigma, g.heading_wn_radps, g.heading_zeta

    def reset(self) -> None:
        """Clear filters and integrals (start of a run, or after a replan)."""
        self._t_s = None
        self._e_int_m = 0.0
        self._r_filt = 0.0
        self._u_int_n = 0.0
        self._lost_since_s = None
        self._last_heading_ref = None
        self._slip = 0.0
        self._backing = False

    @classmethod
    def for_boat(cls, boat: BoatConfig, period_s: float = 0.05,
                 gains: IlosGains | None = None) -> IlosController:
        """Return the controller tuned with a boat's inertia and surge drag (boat.yaml).

        The closed-loop simulation and the live runner both build it here, so the boat
        runs the controller that the Monte Carlo measured.
        """
        return cls(gains=gains or IlosGains(), mass_kg=boat.mass_kg, izz_kgm2=boat.izz_kgm2,
                   surge_drag_d1=boat.drag[0], period_s=period_s)

    def command(self, estimate: StateEstimate, path: Path, t_s: float | None = None
                ) -> tuple[float, float]:
        """Return (F N, T N m) from an estimator's output, gated by its health."""
        health = estimate_health(estimate)
        state = (PlanarState.from_state_estimate(estimate) if health is not Health.LOST
                 else PlanarState(math.nan, math.nan, math.nan))
        return self.compute(state, path, t_s, health)

    def compute(self, state: PlanarState, path: Path, t_s: float | None = None,
                health: Health = Health.OK) -> tuple[float, float]:
        """Return (F N, T N m) for the boat at `state` following `path`.

        Args:
            state: base_link state in map (ignored when `health` is LOST).
            path: the path to follow; it ends at the docked pose.
            t_s: time of the call, s (None: `period_s` after the previous call).
            health: how far `state` can be trusted.
        """
        g = self.gains
        dt = self.period_s if t_s is None or self._t_s is None else max(0.0, t_s - self._t_s)
        now = (self._t_s or 0.0) + dt if t_s is None else t_s
        self._t_s = now
        if health is Health.LOST or not math.isfinite(state.x_m):
            return self._lost(now, dt)
        self._lost_since_s = None
        alpha = dt / (g.rate_filter_tau_s + dt) if dt > 0 else 0.0
        self._r_filt += alpha * (state.r_radps - self._r_filt)

        closest = path.closest_point(state.x_m, state.y_m)
        remaining = path.length_m - closest.s_m
        if remaining <= 1e-9:
            end_x, end_y, end_heading = path.end_pose
            remaining = ((end_x - state.x_m) * math.cos(end_heading)
                         + (end_y - state.y_m) * math.sin(end_heading))
        # Cross-track error positive to the *right* of the path (LOS convention).
        e = -closest.signed_distance_m
        terminal = remaining < g.terminal_m
        delta = g.terminal_lookahead_m if terminal else g.lookahead_m
        denom = (e + g.sigma * self._e_int_m) ** 2 + delta * delta
        if dt > 0 and not terminal and not self._backing and abs(e) < g.integral_band_m:
            # Integrate only near the path (a large initial offset would wind it up and
            # overshoot) and not in the terminal phase: the crab angle learnt on the way
            # in is kept, but the berth is too short to wind it up further.
            self._e_int_m += dt * delta * e / denom
            self._e_int_m = min(g.integral_limit_m, max(-g.integral_limit_m, self._e_int_m))
        # In the slot the hull must lie along the axis: no crab angle there.
        correction = math.atan((e + (0.0 if terminal else g.sigma * self._e_int_m)) / delta)
        if terminal:
            # Terminal: aim at the end point (a straight line with almost no turning, so
            # no sway skid), within terminal_max_angle of the axis; the last few cm keep
            # the axis heading itself. A lateral offset e at distance d then costs only
            # atan(e/d) of final heading and the bow enters the slot nearly centred.
            end_x, end_y, _ = path.end_pose
            if remaining > g.final_align_m:
                bearing = math.atan2(end_y - state.y_m, end_x - state.x_m)
                correction = float(wrap_angle(bearing - closest.heading_rad))
            else:
                correction = 0.0
            limit = g.terminal_max_angle_rad
            correction = min(limit, max(-limit, correction))
        # Drift compensation: steer the *course*, so subtract the measured sideslip (the
        # crab angle a current forces); ILOS's integral only trims what remains.
        if state.u_mps > g.slip_min_speed_mps:
            slip = math.atan2(state.v_mps, state.u_mps)
            slip = min(g.max_slip_rad, max(-g.max_slip_rad, slip))
        else:
            slip = 0.0
        beta = dt / (g.slip_tau_s + dt) if dt > 0 else 0.0
        self._slip += beta * (slip - self._slip)
        if self._backing:
            # Reversing: the same heading change moves the boat the other way sideways.
            correction = -correction
        # Sway decays slowly under quadratic drag at these speeds, so the slip after a turn
        # is real and lasts seconds: the course, not the heading, must point at the path.
        slip_used = self._slip if not terminal else min(g.terminal_max_angle_rad,
                                                        max(-g.terminal_max_angle_rad, self._slip))
        heading_ref = closest.heading_rad + correction - slip_used
        # Go around: too far off the axis close to the slot means a finger ahead; back out
        # along the axis and come in again.
        if g.go_around_min_m < remaining < g.go_around_m and abs(e) > g.go_around_offset_m:
            self._backing = True
        if self._backing and remaining > g.go_around_until_m:
            self._backing = False
        self._last_heading_ref = heading_ref
        heading_error = float(wrap_angle(heading_ref - state.heading_rad))

        wn, zeta, izz = g.heading_wn_radps, g.heading_zeta, self.izz_kgm2
        # Feed the path's turn rate forward so curved paths need no standing error.
        r_ref = closest.curvature_1pm * max(state.u_mps, 0.0)
        torque = izz * (wn * wn * heading_error + 2 * zeta * wn * (r_ref - self._r_filt))
        torque = min(g.max_torque_nm, max(-g.max_torque_nm, torque))

        speed_ref = self._speed_profile(remaining, heading_error, abs(e), health)
        if self._backing:
            speed_ref = -g.back_off_speed_mps
        self.debug = (heading_ref, heading_error, e, remaining, speed_ref)
        return self._surge(speed_ref, state.u_mps, dt), torque

    def _speed_profile(self, remaining_m: float, heading_error_rad: float,
                       cross_track_m: float, health: Health) -> float:
        g = self.gains
        if remaining_m <= 0:
            # Past the end: hold at the docked point (a gentle pull back).
            return max(-g.arrival_speed_mps, 2.0 * remaining_m)
        stop = math.sqrt(g.arrival_speed_mps ** 2 + 2 * g.decel_mps2
                         * max(0.0, remaining_m - g.arrival_m))
        ref = min(g.cruise_speed_mps, stop)
        if remaining_m < g.arrival_m:
            # Slow arrival, ending in a proportional stop at the dock point.
            ref = min(g.arrival_speed_mps, max(0.01, 1.0 * remaining_m))
        # Turn first, then go: the boat turns on the spot.
        align = max(0.0, 1.0 - abs(heading_error_rad) / g.turn_in_place_rad)
        ref *= align
        # Far off the path, slow down (the LOS turn is sharp there); near it keep going
        # so the lateral error still converges at a useful speed.
        ref /= 1.0 + 3.0 * max(0.0, cross_track_m - 0.1)
        if health is Health.DEGRADED:
            ref *= 0.5
        return ref

    def _surge(self, speed_ref_mps: float, u_mps: float, dt: float) -> float:
        g = self.gains
        feedforward = self.surge_drag_d1 * abs(speed_ref_mps) * speed_ref_mps
        error = speed_ref_mps - u_mps
        wanted = feedforward + g.speed_kp * error + self._u_int_n
        saturated = abs(wanted) >= g.max_force_n
        # Conditional integration: do not wind up while the request is clipped.
        if dt > 0 and not (saturated and wanted * error > 0):
            self._u_int_n += g.speed_ki * error * dt
            limit = g.speed_integral_limit_n
            self._u_int_n = min(limit, max(-limit, self._u_int_n))
        return min(g.max_force_n, max(-g.max_force_n, wanted))

    def _lost(self, now_s: float, dt: float) -> tuple[float, float]:
        """Behaviour without a usable estimate: stop, hold, then back off."""
        g = self.gains
        if self._lost_since_s is None:
            self._lost_since_s = now_s
        self._u_int_n = 0.0
        # No pose: damp the rotation we last saw and brake (no surge feedback possible).
        torque = -self.izz_kgm2 * 2 * g.heading_zeta * g.heading_wn_radps * self._r_filt
        self._r_filt *= max(0.0, 1.0 - dt / max(g.rate_filter_tau_s, 1e-3))
        if now_s - self._lost_since_s > g.back_off_after_s:
            back = -self.surge_drag_d1 * g.back_off_speed_mps ** 2
            return back, torque
        return 0.0, torque
