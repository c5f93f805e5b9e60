"""Crab angle: the heading that makes a wanted course over ground in a known current (pure law).

A hull at a steady speed moves through the water along its own axis (the sway drag kills
any sideslip), so over ground it moves at W + c: its water velocity W along the bow plus
the current c. For the ground velocity to point along a course chi at speed V the water
velocity must be

    W = V (cos chi, sin chi) - c,

and the bow must point along W when going ahead and against it when reversing (the
stern leads). Without this, a boat that starts from rest pointing its bow at where it
wants to go is set sideways by the current from the first second on, and the course law
inherits a course 20-40 deg off the path (development docking seed 7, run 6).
"""

from __future__ import annotations

import math

from tags.frames import wrap_angle

__all__ = ["crab_heading"]


def crab_heading(course_rad: float, speed_mps: float, current_xy_mps: tuple[float, float],
                 max_crab_rad: float, deadband_mps: float = 0.0, reverse: bool = False
                 ) -> float:
    """Return the heading whose water velocity carries the boat along a course over ground.

    Args:
        course_rad: wanted direction of motion over ground in map, rad.
        speed_mps: wanted speed over ground, m/s (> 0).
        current_xy_mps: water velocity in map (the drift estimate), m/s.
        max_crab_rad: largest angle between the returned heading and the course (or its
            reverse), rad: a current as fast as the boat would ask for a crab across it.
        deadband_mps: the current's speed is shrunk by this first (an estimate of still
            water is never exactly zero), m/s.
        reverse: the boat reverses along the course (the stern leads).

    Returns:
        The heading in map, rad.
    """
    norm = math.hypot(*current_xy_mps)
    scale = max(0.0, norm - deadband_mps) / norm if norm > 0 else 0.0
    # W = V (cos chi, sin chi) - c: the velocity the hull must have through the water.
    water_x = speed_mps * math.cos(course_rad) - scale * current_xy_mps[0]
    water_y = speed_mps * math.sin(course_rad) - scale * current_xy_mps[1]
    crab = float(wrap_angle(math.atan2(water_y, water_x) - course_rad))
    crab = min(max_crab_rad, max(-max_crab_rad, crab))
    heading = course_rad + crab
    return float(wrap_angle(heading + math.pi)) if reverse else heading
