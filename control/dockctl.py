"""The default docking controller: slip-aware path following for a hull that skids.

Why not line-of-sight heading guidance (ILOS, berth's controller until 40ba4f7): in this
3-DOF model (the thesis's
drag, quadratic only: D2 |v| v with D2 = 15) a change of heading does not turn the
velocity; only the hull's sway drag and the thrust's sideways component do. A steady
turn of radius R skids at atan(sqrt(m / (D2 R))) (35 deg at R = 0.3 m, at any speed),
and the sway left after a turn decays like 1 / t, carrying the boat 10-20 cm sideways
after a turn at docking speeds. A LOS law that points the *bow* at the path therefore
overshoots the path or leaves a standing offset; on development seeds it docked 3 of 20
starts with the true state and no drift.

This law controls the *course* through the lateral force that the heading offset makes:

- cross-track: in path coordinates, a second-order law in arc length (gains per metre,
  so the same slip angle is asked for at any speed),
      a_n = kappa V^2 - V^2 (k^2 e + 2 zeta k e' + k_i int e ds),   e' = de/ds,
  where e is the signed offset (left positive) and V the ground speed;
- the lateral force m a_n (perpendicular to the velocity) comes from a heading offset
  delta between the bow and the course: at a steady speed the thrust and the surge drag
  both lie along the hull and cancel sideways, so it is the flow on the hull alone,
  D2 V^2 sin(delta) |sin(delta)|; solving for delta gives the heading reference
  psi_ref = course + delta (|delta| <= max_slip). Both sides scale with V^2: a moving
  boat turns no tighter than m / (D2 sin^2(max_slip)) (0.45 m) at any speed;
- below `course_speed_mps` the course is undefined: the bow points at the path
  (LOS, lookahead `lookahead_m`) and the boat turns on the spot before it moves;
- surge: a speed profile that arrives at `arrival_speed_mps` and stops on the dock
  point, drag feedforward D1 |u| u plus PI with conditional integration (anti-windup);
- heading: PD in the boat's units (Izz wn^2, 2 zeta wn Izz) on a low-pass filtered yaw
  rate, so estimator noise is not turned into torque;
- in the berth (`terminal_m` from the end) the heading reference stays within
  `terminal_max_angle_rad` of the dock axis;
- go-around: too far off the axis close to the slot, back out along the axis and come in
  again;
- estimate health: LOST holds (no surge, damp the rotation), then backs off slowly after
  `back_off_after_s`; DEGRADED halves the speed.
- drift: the flow on the hull is the *water-relative* velocity W = V - c. A drift
  observer (control/drift.py: the no-current model driven by the allocated surge force,
  against the estimate's ground velocity) gives c; the course law's lateral force is
  D2 W^2 sin(delta)|sin(delta)| about the water course (the bow crabs into a cross
  current), and the surge feedforward is D1 on the water-relative surge speed;
- velocity: the course law, the surge loop and the hold read the ground velocity
  filtered through the same model (`DriftObserver.ground_velocity_mps`: the thrust's effect
  at once, the estimate's ~2 cm/s of noise averaged); truth in the loop reads it as is;
- hold: from `HoldGains.enter_m` before the dock point, control/hold.py replaces the
  course law and the speed profile: an along-axis PD onto the dock point, and lateral
  force from tilting the thrust within the docked tolerance, with a surge dither when
  the steady thrust is too small to tilt (`hold = None` turns it off).

The controller has state (filters, integrals): one per run, `reset` clears it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from control.allocation import allocate
from control.boat import BoatConfig
from control.crab import crab_heading
from control.dock_gains import DockGains
from control.drift import DriftObserver
from control.health import Health, estimate_health
from control.hold import HoldGains, HoldInput, hold_command
from control.state import PlanarState
from planning.path import Path
from planning.progress import PathProgress
from tags.frames import wrap_angle
from tags.types import StateEstimate

__all__ = ["DockController", "DockGains"]


@dataclass
class DockController:
    """Slip-aware course control along a path that ends at the docked pose (module doc).

    Attributes:
        gains: the tuning.
        mass_kg, izz_kgm2, surge_drag_d1, sway_drag_d2: boat.yaml's inertia and drag.
        cg_x_m: the cg's x in base_link (boat.yaml cg_offset), m.
        period_s: the step assumed when `compute` is called without a time.
    """

    gains: DockGains = field(default_factory=DockGains)
    mass_kg: float = 2.2
    izz_kgm2: float = 0.0978
    surge_drag_d1: float = 4.17
    sway_drag_d2: float = 15.0
    cg_x_m: float = -0.03
    period_s: float = 0.05
    name: str = "dock"
    debug: tuple[float, ...] = field(default=(), init=False, repr=False)
    _t_s: float | None = field(default=None, init=False, repr=False)
    _e_int: float = field(default=0.0, init=False, repr=False)
    _r_filt: float = field(default=0.0, init=False, repr=False)
    _u_int_n: float = field(default=0.0, init=False, repr=False)
    _lost_since_s: float | None = field(default=None, init=False, repr=False)
    _backing: bool = field(default=False, init=False, repr=False)
    _v_filt: tuple[float, float] | None = field(default=None, init=False, repr=False)
    observer: DriftObserver = field(default_factory=DriftObserver)
    hold: HoldGains | None = field(default_factory=HoldGains)
    boat: BoatConfig | None = field(default=None, repr=False)
    _holding: bool = field(default=False, init=False, repr=False)
    _tilt_n: float | None = field(default=None, init=False, repr=False)
    _force_n: float = field(default=0.0, init=False, repr=False)
    progress: PathProgress = field(default_factory=PathProgress, repr=False)

    @classmethod
    def for_boat(cls, boat: BoatConfig, period_s: float = 0.05,
                 gains: DockGains | None = None) -> DockController:
        """Return the controller with a boat's inertia and drag (boat.yaml).

        The closed-loop simulation, `dock-mc` and the live runner all build it here, so
        the boat runs the controller that the Monte Carlo measured.
        """
        return cls(gains=gains or DockGains(), mass_kg=boat.mass_kg, izz_kgm2=boat.izz_kgm2,
                   surge_drag_d1=boat.drag[0], sway_drag_d2=boat.drag[1],
                   cg_x_m=float(boat.cg_offset_m[0]), period_s=period_s,
                   observer=DriftObserver.for_boat(boat), boat=boat)

    @property
    def gains_tuple(self) -> tuple[float, ...]:
        """(k, zeta, wn, heading zeta) for logs."""
        g = self.gains
        return g.converge_1pm, g.zeta, g.heading_wn_radps, g.heading_zeta

    def reset(self) -> None:
        """Clear filters, integrals and the drift estimate (start of a run)."""
        self.on_replan()
        self.observer.reset()
        self._force_n = 0.0

    def on_replan(self) -> None:
        """Clear filters and integrals but keep the drift estimate (the water is the same)."""
        self._holding = False
        self._tilt_n = None
        self.progress.reset()
        self._t_s = None
        self._e_int = 0.0
        self._r_filt = 0.0
        self._u_int_n = 0.0
        self._lost_since_s = None
        self._backing = False
        self._v_filt = None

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
            state: base_link state in map, ground-referenced body velocities.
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

        # Near where it was: a path that doubles back has two legs at one place.
        closest = self.progress.closest(path, state.x_m, state.y_m, self._backing)
        remaining = path.length_m - closest.s_m
        end_x, end_y, end_heading = path.end_pose
        if remaining <= 1e-9:
            remaining = ((end_x - state.x_m) * math.cos(end_heading)
                         + (end_y - state.y_m) * math.sin(end_heading))
        e = closest.signed_distance_m
        path_heading = closest.heading_rad
        c, s = math.cos(state.heading_rad), math.sin(state.heading_rad)
        # The course is the cg's: base_link's sway carries r x (its lever to the cg),
        # which at docking speeds is as large as the velocity itself while turning.
        v_cg = state.v_mps + self.cg_x_m * self._r_filt
        current_x, current_y = self.observer.update((state.u_mps, v_cg), state.heading_rad,
                                                    self._r_filt, self._force_n, dt)
        u_cg, v_cg = self.observer.ground_velocity_mps
        vx = c * u_cg - s * v_cg
        vy = s * u_cg + c * v_cg
        # The course law's gain on the course angle is ~8 rad/rad: low-pass the velocity
        # (the course itself turns at ~0.1 rad/s, so a few tenths of a second cost little).
        if self._v_filt is None:
            self._v_filt = (vx, vy)
        else:
            gamma = dt / (g.velocity_filter_tau_s + dt) if dt > 0 else 0.0
            self._v_filt = (self._v_filt[0] + gamma * (vx - self._v_filt[0]),
                            self._v_filt[1] + gamma * (vy - self._v_filt[1]))
        if self.hold is not None and not self._backing:
            held = self._hold(state, (vx, vy), self._v_filt, (current_x, current_y), path,
                              remaining, now, dt)
            if held is not None:
                return held
        vx, vy = self._v_filt
        speed = math.hypot(vx, vy)
        # Through the water: the flow on the hull, hence the authority, is the boat's.
        water_x, water_y = vx - current_x, vy - current_y
        water_speed = math.hypot(water_x, water_y)
        steer_speed = min(speed, water_speed)
        terminal = remaining < g.terminal_m

        if g.go_around_min_m < remaining < g.go_around_m and abs(e) > g.go_around_offset_m:
            self._backing = True
        if self._backing and remaining > g.go_around_until_m:
            self._backing = False

        # Low speed: aim at a point `lookahead_m` ahead on the path (a carrot), which
        # stays on the outgoing leg when the boat stops past a sharp corner.
        carrot_x, carrot_y = path.look_ahead(closest.s_m, g.lookahead_m)
        los = math.atan2(carrot_y - state.y_m, carrot_x - state.x_m)
        # Crab into the drift: the boat is about to move off along the bow, and it should
        # head over ground for the carrot at the speed it will reach, not be set by the
        # current (the course law inherits a course 20-40 deg off otherwise).
        los = crab_heading(los, self._go_speed(remaining), (current_x, current_y),
                           g.max_crab_rad, g.crab_deadband_mps)
        if self._backing:
            # Reversing along the axis, the stern leads, on a course over ground bent back
            # onto the axis, crabbed into the drift: backing out slowly, a cross current
            # otherwise sets the boat further off than it came in, and it comes in off
            # again.
            heading_ref = crab_heading(
                path_heading + math.pi + math.atan2(e, 4 * g.lookahead_m),
                g.back_off_speed_mps, (current_x, current_y), g.max_crab_rad,
                g.crab_deadband_mps, reverse=True)
        elif steer_speed < g.course_speed_mps:
            # In the berth a slow boat keeps the axis: pointing the bow at the path
            # there only turns the hull under a velocity it keeps (sway).
            heading_ref = end_heading if terminal else los
        else:
            heading_ref = self._course_heading(vx, vy, speed, water_x, water_y, e,
                                               path_heading, closest.curvature_1pm,
                                               terminal, dt)
            # Blend into the LOS reference at low speed, where the course is noise.
            weight = min(1.0, (steer_speed - g.course_speed_mps) / g.course_speed_mps)
            low = end_heading if terminal else los
            heading_ref = low + weight * float(wrap_angle(heading_ref - low))
        if terminal and not self._backing:
            limit = g.terminal_max_angle_rad
            offset = float(wrap_angle(heading_ref - end_heading))
            heading_ref = end_heading + min(limit, max(-limit, offset))
        heading_error = float(wrap_angle(heading_ref - state.heading_rad))

        wn, zeta, izz = g.heading_wn_radps, g.heading_zeta, self.izz_kgm2
        # A sharp corner is taken stopped, turning on the spot: its curvature (tens of
        # 1/m) times a creep speed is no yaw rate to follow but a kick into a limit cycle.
        kappa = closest.curvature_1pm if abs(closest.curvature_1pm) < g.corner_curvature_1pm \
            else 0.0
        r_ref = kappa * max(state.u_mps, 0.0)
        torque = izz * (wn * wn * heading_error + 2 * zeta * wn * (r_ref - self._r_filt))
        torque = min(g.max_torque_nm, max(-g.max_torque_nm, torque))

        speed_ref = self._speed_profile(remaining, heading_error, abs(e), health)
        speed_ref = min(speed_ref, self._corner_speed(path, closest.s_m))
        if self._backing:
            speed_ref = -g.back_off_speed_mps
        self.debug = (heading_ref, heading_error, e, remaining, speed_ref)
        # The surge drag sees the speed through the water: the current along the hull.
        current_u = c * current_x + s * current_y
        force = self._surge(speed_ref, u_cg, current_u, dt)
        self._applied(force, torque)
        return force, torque

    def _course_heading(self, vx: float, vy: float, speed: float, water_x: float,
                        water_y: float, e: float, path_heading: float, curvature_1pm: float,
                        terminal: bool, dt: float) -> float:
        """Return the heading whose offset from the water course makes the force wanted.

        Args:
            vx, vy, speed: cg velocity over ground in map and its norm, m/s (the path
                and its gains are over ground).
            water_x, water_y: cg velocity through the water in map, m/s (the flow on the
                hull: the bow is offset from it, which crabs into a current).
        """
        g = self.gains
        course = math.atan2(vy, vx)
        # de/ds from the course's angle to the path (left positive).
        e_prime = math.tan(max(-1.2, min(1.2, float(wrap_angle(course - path_heading)))))
        ds = speed * dt
        if ds > 0 and not terminal and abs(e) < g.integral_band_m and abs(e_prime) < 0.1:
            self._e_int += e * ds
            self._e_int = min(g.integral_limit_m2, max(-g.integral_limit_m2, self._e_int))
        k = g.converge_1pm
        a_n = speed * speed * (curvature_1pm - k * k * e - 2 * g.zeta * k * e_prime
                               - g.integral_1pm2 * self._e_int)
        # The path normal and the velocity normal differ by the course error; project.
        a_perp = a_n * math.cos(float(wrap_angle(course - path_heading)))
        # The flow's force is normal to the water velocity, which is the ground velocity
        # turned by the crab angle beta: its share normal to the track is cos(beta).
        water_course = math.atan2(water_y, water_x)
        crab = float(wrap_angle(course - water_course))
        force_n = self.mass_kg * a_perp / max(0.5, math.cos(crab))
        # At a steady speed the thrust and the surge drag both lie along the hull and
        # cancel sideways too: the lateral force is the flow on the hull alone,
        # D2 W^2 sin(delta) |sin(delta)|, W the speed through the water.
        drag = self.sway_drag_d2 * (water_x * water_x + water_y * water_y)
        ratio = abs(force_n) / drag if drag > 1e-12 else 1.0
        # sqrt has an infinite gain at zero, which turned estimate noise into rudder
        # chatter: below `linear_slip_rad` the map is the tangent line instead.
        knee = math.sin(g.linear_slip_rad)
        sin_delta = ratio / knee if ratio < knee * knee else math.sqrt(ratio)
        delta = math.asin(min(1.0, sin_delta))
        delta = math.copysign(min(delta, g.max_slip_rad), force_n)
        return water_course + delta

    def _hold(self, state: PlanarState, velocity: tuple[float, float],
              smooth: tuple[float, float], current: tuple[float, float], path: Path,
              remaining: float, now_s: float, dt: float) -> tuple[float, float] | None:
        """Return (F, T) holding the dock point against the drift, or None off the berth.

        Args:
            velocity, smooth: cg velocity over ground in map and its low-pass, m/s (the
                lateral loop reads the low-pass: an estimator's velocity noise would
                swing the bow; the along-axis loop tracks the dither and cannot wait).
            current: the drift estimate in map, m/s.
            dt: time since the previous call, s (the tilt's low-pass).
        """
        assert self.hold is not None
        end_x, end_y, end_heading = path.end_pose
        ct, st = math.cos(end_heading), math.sin(end_heading)
        dx, dy = state.x_m - end_x, state.y_m - end_y
        along, lateral = ct * dx + st * dy, -st * dx + ct * dy
        if remaining < self.hold.enter_m and abs(lateral) < self.gains.go_around_offset_m:
            self._holding = True
        elif remaining > self.hold.enter_m + 0.1:
            self._holding = False
        if not self._holding:
            self._tilt_n = None
            return None
        view = HoldInput(along, lateral, ct * velocity[0] + st * velocity[1],
                         -st * smooth[0] + ct * smooth[1],
                         ct * current[0] + st * current[1], -st * current[0] + ct * current[1],
                         now_s, self._tilt_n)
        offset, rate, accel, force, feedback = hold_command(
            view, self.mass_kg, self.surge_drag_d1, self.sway_drag_d2, self.hold)
        if self._tilt_n is None:
            self._tilt_n = feedback
        self._tilt_n += dt / (self.hold.tilt_filter_tau_s + dt) * (feedback - self._tilt_n)
        g = self.gains
        heading_error = float(wrap_angle(end_heading + offset - state.heading_rad))
        wn, zeta, izz = self.hold.heading_wn_radps, g.heading_zeta, self.izz_kgm2
        torque = izz * (accel + wn * wn * heading_error + 2 * zeta * wn * (rate - self._r_filt))
        torque = min(g.max_torque_nm, max(-g.max_torque_nm, torque))
        self.debug = (end_heading + offset, heading_error, lateral, remaining, 0.0)
        self._applied(force, torque)
        return force, torque

    def _applied(self, force_n: float, torque_nm: float) -> None:
        """Remember the surge force the motors will make of (F, T), for the observer.

        A turn on the spot saturates the pair and the allocation gives torque priority:
        the force the hull feels can be a fraction of the request, and a drift observer
        fed the request reads the difference as a current.
        """
        if self.boat is None:
            self._force_n = force_n
            return
        out = allocate(force_n, torque_nm, self.boat)
        self._force_n = out.left_n + out.right_n

    def _corner_speed(self, path: Path, s_m: float) -> float:
        """Return the speed that lets the boat stop on the next sharp corner, m/s.

        A moving boat turns no tighter than m / (D2 sin^2(max_slip)) *at any speed*
        (quadratic drag scales the lateral force with V^2 as the turn needs it), so the
        planner keeps sharper corners sharp and the boat stops on them and turns on the
        spot: the profile brakes to `corner_speed_mps` there.
        """
        g = self.gains
        arc = path.s_m
        # Strictly ahead: a boat whose closest point is the corner itself has reached
        # it (past a hairpin's vertex the closest point stays on it); the turn-first
        # gate of the speed profile decides when it moves on. Counting that corner
        # kept such a boat creeping at `corner_speed_mps`: 0.2 m took 40 s.
        lo, hi = np.searchsorted(arc, [s_m + 1e-3, s_m + g.corner_lookahead_m], side="right")
        sharp = np.flatnonzero(np.abs(path.curvature_1pm[lo:hi]) > g.corner_curvature_1pm)
        if len(sharp) == 0:
            return g.cruise_speed_mps
        ahead = max(0.0, float(arc[lo + sharp[0]]) - s_m)
        return min(g.cruise_speed_mps,
                   math.sqrt(g.corner_speed_mps ** 2 + 2 * g.corner_decel_mps2 * ahead))

    def _go_speed(self, remaining_m: float) -> float:
        """Return the speed a boat setting off `remaining_m` from the end will reach, m/s."""
        g = self.gains
        stop = math.sqrt(g.arrival_speed_mps ** 2 + 2 * g.decel_mps2
                         * max(0.0, remaining_m - g.arrival_m))
        return max(2 * g.course_speed_mps, min(g.cruise_speed_mps, stop))

    def _speed_profile(self, remaining_m: float, heading_error_rad: float,
                       cross_track_m: float, health: Health) -> float:
        g = self.gains
        if remaining_m <= 0:
            # Past the end: a gentle pull back to the dock point.
            return max(-g.arrival_speed_mps, 1.0 * remaining_m)
        stop = math.sqrt(g.arrival_speed_mps ** 2 + 2 * g.decel_mps2
                         * max(0.0, remaining_m - g.arrival_m))
        if remaining_m < 0.01:
            return max(0.0, 0.5 * remaining_m)
        ref = min(g.cruise_speed_mps, stop)
        if remaining_m < g.arrival_m:
            # Brake late and hard (reverse thrust stops the boat in a centimetre): at
            # crawling speed the hull has no lateral authority left and any sway drifts.
            ref = min(ref, g.arrival_speed_mps * max(0.15, remaining_m / g.arrival_m))
        # Turn first, then go: the velocity a boat gains keeps the course it had then
        # (turning the bow later barely turns it), so it must point before it moves.
        ref *= min(1.0, max(0.0, (g.turn_in_place_rad - abs(heading_error_rad))
                            / (g.turn_in_place_rad - g.go_heading_rad)))
        ref /= 1.0 + 3.0 * max(0.0, cross_track_m - 0.1)
        if health is Health.DEGRADED:
            ref *= 0.5
        return ref

    def _surge(self, speed_ref_mps: float, u_mps: float, current_u_mps: float,
               dt: float) -> float:
        g = self.gains
        water_ref = speed_ref_mps - current_u_mps
        feedforward = self.surge_drag_d1 * abs(water_ref) * water_ref
        error = speed_ref_mps - u_mps
        wanted = feedforward + g.speed_kp * error + self._u_int_n
        saturated = abs(wanted) >= g.max_force_n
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
        torque = -self.izz_kgm2 * 2 * g.heading_zeta * g.heading_wn_radps * self._r_filt
        self._r_filt *= max(0.0, 1.0 - dt / max(g.rate_filter_tau_s, 1e-3))
        if now_s - self._lost_since_s > g.back_off_after_s:
            return -self.surge_drag_d1 * g.back_off_speed_mps ** 2, torque
        return 0.0, torque
