"""The planar state record controllers consume (base_link pose in map, FLU body rates)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tags.frames import pose3_to_pose2d
from tags.types import FloatArray, StateEstimate

__all__ = ["PlanarState"]


@dataclass(frozen=True)
class PlanarState:
    """Where base_link is and how it moves, in the plane.

    Attributes:
        x_m, y_m: base_link position in map, m.
        heading_rad: heading, CCW from map +x, rad.
        u_mps, v_mps: base_link velocity over ground in base_link (forward, left), m/s.
        r_radps: yaw rate, CCW positive, rad/s.
    """

    x_m: float
    y_m: float
    heading_rad: float
    u_mps: float = 0.0
    v_mps: float = 0.0
    r_radps: float = 0.0

    @classmethod
    def from_array(cls, state6: FloatArray) -> PlanarState:
        """Build from (x, y, heading, u, v, r)."""
        x, y, heading, u, v, r = (float(value) for value in state6)
        return cls(x, y, heading, u, v, r)

    def to_array(self) -> FloatArray:
        """Return (x, y, heading, u, v, r)."""
        return np.array([self.x_m, self.y_m, self.heading_rad, self.u_mps, self.v_mps,
                         self.r_radps])

    @classmethod
    def from_state_estimate(cls, estimate: StateEstimate) -> PlanarState:
        """Project an estimator's StateEstimate onto the plane (roll and pitch ignored)."""
        x, y, heading = pose3_to_pose2d(estimate.T_map_base)
        vx, vy = float(estimate.velocity_map_mps[0]), float(estimate.velocity_map_mps[1])
        c, s = math.cos(heading), math.sin(heading)
        # Map velocity into the heading-aligned body axes: R(psi)^T v.
        return cls(x, y, heading, c * vx + s * vy, -s * vx + c * vy,
                   float(estimate.angular_velocity_base_radps[2]))
