"""The docking controller's tuning, `DockGains` (its laws: control/dockctl.py)."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["DockGains"]


@dataclass(frozen=True)
class DockGains:
    """Tuning of `DockController` (development seeds < 1000 only).

    Attributes:
        converge_1pm: k of the cross-track law, 1/m (1/k is the convergence distance).
        zeta: damping of the cross-track law.
        integral_1pm2: k_i of the cross-track law, 1/m^2.
        integral_band_m: integrate only while |e| is below this, m.
        integral_limit_m2: clamp on int e ds, m^2.
        max_slip_rad: largest heading offset from the course, rad.
        linear_slip_rad: below this offset the force-to-offset map is linear, rad.
        course_speed_mps: above this ground speed the course law steers, m/s.
        lookahead_m: LOS lookahead at low speed, m.
        heading_wn_radps, heading_zeta: heading loop.
        rate_filter_tau_s: yaw-rate low-pass, s.
        velocity_filter_tau_s: low-pass of the velocity the course law reads, s.
        cruise_speed_mps, arrival_speed_mps, arrival_m, decel_mps2: speed profile.
        turn_in_place_rad, go_heading_rad: the surge reference is zero above the first
            heading error and full below the second.
        speed_kp, speed_ki, speed_integral_limit_n: surge PI (N s/m, N/m, N).
        max_force_n, max_torque_nm: request limits.
        corner_curvature_1pm, corner_lookahead_m, corner_speed_mps, corner_decel_mps2:
            path curvature above this within the lookahead is a corner: brake at the
            deceleration to arrive there at the corner speed.
        terminal_m, terminal_max_angle_rad: the berth phase and its heading limit.
        go_around_m, go_around_offset_m, go_around_until_m, go_around_min_m: go-around.
        back_off_after_s, back_off_speed_mps: lost-estimate behaviour.
        max_crab_rad: largest crab into the drift estimate at low speed (control/crab.py;
            0 turns it off), rad.
        crab_deadband_mps: the drift estimate is shrunk by this before the crab, m/s.
    """

    converge_1pm: float = 3.0
    zeta: float = 1.5
    integral_1pm2: float = 2.0
    integral_band_m: float = 0.03
    integral_limit_m2: float = 0.05
    max_slip_rad: float = math.radians(35.0)
    linear_slip_rad: float = math.radians(10.0)
    course_speed_mps: float = 0.05
    lookahead_m: float = 0.3
    heading_wn_radps: float = 2.5
    heading_zeta: float = 0.9
    rate_filter_tau_s: float = 0.08
    velocity_filter_tau_s: float = 0.3
    cruise_speed_mps: float = 0.15
    arrival_speed_mps: float = 0.04
    arrival_m: float = 0.08
    decel_mps2: float = 0.06
    corner_decel_mps2: float = 0.03
    turn_in_place_rad: float = math.radians(12.0)
    go_heading_rad: float = math.radians(3.0)
    speed_kp: float = 8.0
    speed_ki: float = 1.5
    speed_integral_limit_n: float = 0.4
    max_force_n: float = 2.5
    max_torque_nm: float = 0.25
    corner_curvature_1pm: float = 5.0
    corner_lookahead_m: float = 0.6
    corner_speed_mps: float = 0.005
    terminal_m: float = 0.3
    terminal_max_angle_rad: float = math.radians(8.0)
    go_around_m: float = 0.3
    go_around_offset_m: float = 0.05
    go_around_until_m: float = 1.0
    go_around_min_m: float = 0.1
    back_off_after_s: float = 3.0
    back_off_speed_mps: float = 0.05
    max_crab_rad: float = math.radians(35.0)
    crab_deadband_mps: float = 0.01
