"""Water-drift (current) observer for the docking controller (functional core + a small shell).

Drag acts on the velocity through the water, w = g - R(psi)^T c (g the cg's body velocity
over ground, c the steady current in map). For a current that is uniform and steady the
water-relative velocity obeys the model *without* current exactly: d/dt (R^T c) = -r x R^T c
cancels the Coriolis terms' share of the current, so (control.dynamics, FLU)

    m w_u' = F + m w_v r - D1 |w_u| w_u
    m w_v' =   - m w_u r - D2 |w_v| w_v - D3 |w_v| r.

The observer integrates that model from the commanded surge force and the measured yaw
rate, and compares it with what the estimator says the boat does over ground:

    e  = g - R^T c_hat - w_hat                 (body velocity innovation, m/s)
    w_hat' = f(w_hat, F, r) + L e
    c_hat' = K R e                             (the innovation is blamed on the current)

Linearised per axis with the drag slope a = -2 D |w| / m, the errors obey
[w~, c~]' = [[a - L, -L], [-K, -K]] [w~, c~]: the determinant is |a| K, so the current is
observable only through the drag (a still hull in still-looking water says nothing about
the water) and converges no faster than the drag rate |a|; L > 0 only slows that, so L
is small and serves to bleed off model errors (thrust into a wall, motor mismatch).
K trades convergence against the waves' orbital velocity (2.5 s period) leaking in.

The same model also filters the velocity the controller steers by. An estimator's velocity
is noisy (fg's, from 3 mm tag positions at 15 Hz and a 0.05 m/s^2/sqrt(Hz) accelerometer:
about 2 cm/s rms, correlated over ~0.1 s), and the course law turns a course-angle error
into ~8x the heading reference, so that noise became torque: fed to a controller on the
true state, 2 cm/s of it cut a development Monte Carlo from 5 of 8 docked to 1 of 8. A
second water velocity state is predicted by the model and corrected with the steady-state
Kalman gain of measurement noise `velocity_noise_mps` against the model's unexplained
acceleration `model_accel_noise_mps2`: the thrust's effect enters at once (no low-pass
lag), the noise is averaged, and with zero measurement noise it is the measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from control.boat import BoatConfig

__all__ = ["DriftGains", "DriftObserver", "drift_observer_step", "steady_state_gain",
           "water_derivative"]


@dataclass(frozen=True)
class DriftGains:
    """Tuning of `DriftObserver` (development seeds < 1000 only).

    Attributes:
        velocity_gain_1ps: L, pull of the model velocity toward the measured one, 1/s.
        current_gain_1ps: K, rate at which the innovation moves the current estimate, 1/s.
        max_current_mps: clamp on the estimate's magnitude, m/s.
        max_innovation_mps: larger innovations (contacts, estimate jumps) are clipped, m/s.
        velocity_noise_mps: the estimate's velocity noise the velocity filter assumes, m/s
            (0: the velocity is used as measured).
        model_accel_noise_mps2: acceleration the model does not explain (waves, thrust
            error), m/s^2/sqrt(Hz).
    """

    velocity_gain_1ps: float = 0.1
    current_gain_1ps: float = 0.4
    max_current_mps: float = 0.25
    max_innovation_mps: float = 0.1
    velocity_noise_mps: float = 0.02
    model_accel_noise_mps2: float = 0.01


def water_derivative(wu: float, wv: float, force_n: float, r_radps: float, mass_kg: float,
                     drag_d123: tuple[float, float, float]) -> tuple[float, float]:
    """Return d/dt of the water-relative body velocity: the no-current model of
    control.dynamics (module docstring), m/s^2."""
    d1, d2, d3 = drag_d123
    du = (force_n + mass_kg * wv * r_radps - d1 * abs(wu) * wu) / mass_kg
    dv = (-mass_kg * wu * r_radps - d2 * abs(wv) * wv - d3 * abs(wv) * r_radps) / mass_kg
    return du, dv


def steady_state_gain(noise_mps: float, accel_noise_mps2: float, dt_s: float) -> float:
    """Return the steady-state Kalman gain of a velocity measured with `noise_mps` each
    `dt_s` whose model drifts by `accel_noise_mps2` (per sqrt(Hz)) between measurements."""
    r = noise_mps * noise_mps
    q = accel_noise_mps2 * accel_noise_mps2 * dt_s
    if r <= 0.0:
        return 1.0
    prior = 0.5 * (q + math.sqrt(q * q + 4.0 * q * r))
    return prior / (prior + r)


def drift_observer_step(water_uv_mps: tuple[float, float], current_xy_mps: tuple[float, float],
                        ground_uv_mps: tuple[float, float], heading_rad: float,
                        r_radps: float, force_n: float, dt_s: float, mass_kg: float,
                        drag_d123: tuple[float, float, float], gains: DriftGains
                        ) -> tuple[tuple[float, float], tuple[float, float]]:
    """Advance the observer one step (explicit Euler; the model is slow next to dt).

    Args:
        water_uv_mps: w_hat, cg velocity through the water in body (FLU), m/s.
        current_xy_mps: c_hat, water velocity in map, m/s.
        ground_uv_mps: g, the estimate's cg velocity over ground in body, m/s.
        heading_rad: psi, rad.
        r_radps: yaw rate, rad/s.
        force_n: surge force applied over the step (the previous command), N.
        dt_s: step, s.
        mass_kg: m; drag_d123: D1, D2, D3 (boat.yaml).
        gains: L, K and clamps.

    Returns:
        (w_hat, c_hat) after the step.
    """
    wu, wv = water_uv_mps
    cx, cy = current_xy_mps
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    # e = g - R^T c_hat - w_hat, clipped so one contact or estimate jump cannot throw
    # the estimate across the range.
    lim = gains.max_innovation_mps
    eu = min(lim, max(-lim, ground_uv_mps[0] - (c * cx + s * cy) - wu))
    ev = min(lim, max(-lim, ground_uv_mps[1] - (-s * cx + c * cy) - wv))
    du, dv = water_derivative(wu, wv, force_n, r_radps, mass_kg, drag_d123)
    L, K = gains.velocity_gain_1ps, gains.current_gain_1ps
    wu += dt_s * (du + L * eu)
    wv += dt_s * (dv + L * ev)
    # c_hat' = K R e (the innovation in map).
    cx += dt_s * K * (c * eu - s * ev)
    cy += dt_s * K * (s * eu + c * ev)
    norm = math.hypot(cx, cy)
    if norm > gains.max_current_mps:
        cx, cy = cx * gains.max_current_mps / norm, cy * gains.max_current_mps / norm
    return (wu, wv), (cx, cy)


@dataclass
class DriftObserver:
    """The observer's state over a run (see the module docstring).

    Attributes:
        mass_kg: m; drag_d123: D1, D2, D3, SI (boat.yaml).
        gains: the tuning.
    """

    mass_kg: float = 2.2
    drag_d123: tuple[float, float, float] = (4.17, 15.0, 1.0)
    gains: DriftGains = field(default_factory=DriftGains)
    water_uv_mps: tuple[float, float] | None = field(default=None, init=False)
    current_xy_mps: tuple[float, float] = field(default=(0.0, 0.0), init=False)
    filtered_uv_mps: tuple[float, float] | None = field(default=None, init=False)
    ground_velocity_mps: tuple[float, float] = field(default=(0.0, 0.0), init=False)

    @classmethod
    def for_boat(cls, boat: BoatConfig, gains: DriftGains | None = None) -> DriftObserver:
        """Return the observer with a boat's mass and drag."""
        return cls(mass_kg=boat.mass_kg, drag_d123=(boat.drag[0], boat.drag[1], boat.drag[2]),
                   gains=gains or DriftGains())

    def reset(self) -> None:
        """Forget the water (a new run; a replan keeps it: the water did not change)."""
        self.water_uv_mps = None
        self.current_xy_mps = (0.0, 0.0)
        self.filtered_uv_mps = None
        self.ground_velocity_mps = (0.0, 0.0)

    def update(self, ground_uv_mps: tuple[float, float], heading_rad: float, r_radps: float,
               force_n: float, dt_s: float) -> tuple[float, float]:
        """Fold in one measurement and return the current estimate in map, m/s.

        Also advances the velocity filter: `ground_velocity_mps` is then the cg's body
        velocity over ground filtered through the model.

        Args:
            ground_uv_mps: the cg's body velocity over ground (FLU), m/s.
            heading_rad: heading, rad; r_radps: yaw rate, rad/s.
            force_n: the surge force commanded over the last `dt_s`, N.
            dt_s: time since the previous update, s.
        """
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        if self.water_uv_mps is None:
            cx, cy = self.current_xy_mps
            self.water_uv_mps = (ground_uv_mps[0] - (c * cx + s * cy),
                                 ground_uv_mps[1] - (-s * cx + c * cy))
        elif dt_s > 0:
            self.water_uv_mps, self.current_xy_mps = drift_observer_step(
                self.water_uv_mps, self.current_xy_mps, ground_uv_mps, heading_rad, r_radps,
                force_n, dt_s, self.mass_kg, self.drag_d123, self.gains)
        # The velocity filter, on the current estimate just made.
        cx, cy = self.current_xy_mps
        cu, cv = c * cx + s * cy, -s * cx + c * cy
        meas = (ground_uv_mps[0] - cu, ground_uv_mps[1] - cv)
        if self.filtered_uv_mps is None:
            self.filtered_uv_mps = meas
        elif dt_s > 0:
            wu, wv = self.filtered_uv_mps
            du, dv = water_derivative(wu, wv, force_n, r_radps, self.mass_kg, self.drag_d123)
            wu, wv = wu + dt_s * du, wv + dt_s * dv
            k = steady_state_gain(self.gains.velocity_noise_mps,
                                  self.gains.model_accel_noise_mps2, dt_s)
            self.filtered_uv_mps = (wu + k * (meas[0] - wu), wv + k * (meas[1] - wv))
        self.ground_velocity_mps = (self.filtered_uv_mps[0] + cu, self.filtered_uv_mps[1] + cv)
        return self.current_xy_mps
