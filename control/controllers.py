"""The thesis's docking controllers ("Docking Controllers"), chosen by name from a registry.

Angles (thesis Figure 15, mapped to berth's map frame, all CCW from map +x, wrapped):
    theta  the boat's heading (base_link).
    psi    the path tangent at the closest point of the path.
    phi    the bearing from the boat to the look-ahead point, 0.3 m of arc past the
           closest point.
    kappa  the path curvature at the closest point (1/m, positive turning left).
Torque (CCW positive, FLU; the thesis's errors psi - theta and phi - theta are CCW
differences, so a positive error must turn the boat CCW, i.e. positive FLU torque):

    T = K1 (psi - theta) + K2 (phi - theta) + K3 (kappa - r)
    F = 0.75 / (2 + dist)            on the boat;  0.75 / (1 + dist) in the thesis's MATLAB

with dist the distance from the boat to the path. The thesis feeds kappa (1/m) straight in
as a yaw-rate target; we keep that exactly. The look-ahead point past the path's end lies
on the straight extension of the final heading (see `Path.look_ahead`).

The thesis says nothing about stopping at the dock, where F would still be 0.75/2 N and
the boat, with only quadratic drag to slow it, coasts on for a metre. Berth's addition
(`approach_slowdown_m`, 0 turns it off): over the last metres of path F becomes a speed
regulator: u_ref = max(u_creep, u_cruise * remaining / approach_slowdown_m) with
u_cruise = sqrt(F/D1) while the end is ahead, u_ref = 0 once it is passed, and
F = D1 |u_ref| u_ref + k_speed (u_ref - u), clipped to +-F ("remaining" is the signed
along-path distance to the end).

The forward-angle controller works in the body frame on the target (the path's last
point): F = k_p d_x, T = k_psi atan2(d_y, d_x), (d_x, d_y) the target in base_link.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from control.boat import BoatConfig
from control.errors import ControlError
from control.health import Health
from control.state import PlanarState
from planning.path import Path
from tags.frames import wrap_angle

__all__ = [
    "CONTROLLERS",
    "DOCKING_CONTROLLERS",
    "Controller",
    "ForwardAngleController",
    "HealthGated",
    "PathFollowingController",
    "PathFollowingTerms",
    "make_controller",
    "make_docking_controller",
    "path_following_terms",
]


class Controller(Protocol):
    """Anything that turns a planar state and a path into a surge force and yaw torque."""

    @property
    def name(self) -> str:
        """The registry name."""
        ...

    def compute(self, state: PlanarState, path: Path) -> tuple[float, float]:
        """Return (F N, T N m): surge force along base_link x and CCW yaw torque."""
        ...


@dataclass(frozen=True)
class PathFollowingTerms:
    """The geometric quantities of the path-following law at one instant (all rad, m)."""

    theta_rad: float
    psi_rad: float
    phi_rad: float
    kappa_1pm: float
    distance_m: float
    s_m: float
    remaining_m: float
    """Signed along-path distance to the end, m (negative past it)."""


def path_following_terms(state: PlanarState, path: Path, look_ahead_m: float
                         ) -> PathFollowingTerms:
    """Return theta, psi, phi, kappa and dist of the thesis's path-following law."""
    closest = path.closest_point(state.x_m, state.y_m)
    ahead_x, ahead_y = path.look_ahead(closest.s_m, look_ahead_m)
    dx, dy = ahead_x - state.x_m, ahead_y - state.y_m
    # If the look-ahead point ever collapses onto the boat its bearing is noise; fall back
    # to the path tangent.
    phi = math.atan2(dy, dx) if math.hypot(dx, dy) > 0.05 else closest.heading_rad
    remaining = path.length_m - closest.s_m
    if remaining <= 1e-9:
        # Projected onto the end point: measure the overshoot along the final heading.
        end_x, end_y, end_heading = path.end_pose
        remaining = ((end_x - state.x_m) * math.cos(end_heading)
                     + (end_y - state.y_m) * math.sin(end_heading))
    return PathFollowingTerms(state.heading_rad, closest.heading_rad, phi,
                              closest.curvature_1pm, closest.distance_m, closest.s_m,
                              remaining)


@dataclass(frozen=True)
class PathFollowingController:
    """The thesis's path-following controller.

    Attributes:
        k1: gain on the heading error to the path tangent, N m/rad.
        k2: gain on the heading error to the look-ahead point, N m/rad.
        k3: gain on curvature minus yaw rate, N m s/rad.
        look_ahead_m: arc length from the closest point to the look-ahead point (0.3).
        force_n: numerator of F = force_n / (force_offset_m + dist), N (0.75).
        force_offset_m: 2 on the boat, 1 in the thesis's simulations, m.
        approach_slowdown_m: length of the final speed-regulated approach, m (0: off).
        surge_drag_d1: D1 the approach regulator's feedforward assumes, N s^2/m^2.
        speed_gain: k_speed of the approach regulator, N s/m.
        creep_speed_mps: the regulator's lowest speed before the end is reached, m/s.
    """

    k1: float = 0.5
    k2: float = 20.0
    k3: float = 5.0
    look_ahead_m: float = 0.3
    force_n: float = 0.75
    force_offset_m: float = 2.0
    approach_slowdown_m: float = 0.5
    surge_drag_d1: float = 4.17
    speed_gain: float = 3.0
    creep_speed_mps: float = 0.04
    name: str = "path-following"

    @property
    def gains(self) -> tuple[float, float, float]:
        """(K1, K2, K3)."""
        return self.k1, self.k2, self.k3

    def compute(self, state: PlanarState, path: Path) -> tuple[float, float]:
        """Return (F N, T N m) for the boat at `state` following `path`."""
        terms = path_following_terms(state, path, self.look_ahead_m)
        heading_error = float(wrap_angle(terms.psi_rad - terms.theta_rad))
        bearing_error = float(wrap_angle(terms.phi_rad - terms.theta_rad))
        torque = (self.k1 * heading_error + self.k2 * bearing_error
                  + self.k3 * (terms.kappa_1pm - state.r_radps))
        force = self.force_n / (self.force_offset_m + terms.distance_m)
        if self.approach_slowdown_m > 0 and terms.remaining_m < self.approach_slowdown_m:
            cruise_mps = math.sqrt(force / self.surge_drag_d1)
            # Creep (not stop) until the end is passed so the heading terms can still
            # remove a lateral offset; past the end, brake to a stop.
            speed_ref = (max(self.creep_speed_mps,
                             cruise_mps * terms.remaining_m / self.approach_slowdown_m)
                         if terms.remaining_m > 0 else 0.0)
            # Feedforward holds u_ref against quadratic drag; feedback brakes the excess.
            wanted = (self.surge_drag_d1 * abs(speed_ref) * speed_ref
                      + self.speed_gain * (speed_ref - state.u_mps))
            force = min(force, max(-force, wanted))
        return force, torque


@dataclass(frozen=True)
class ForwardAngleController:
    """The thesis's forward-angle controller: drive at the target, turn toward it.

    Attributes:
        k_p: surge gain on the target's forward distance, N/m.
        k_psi: torque gain on the target bearing in the body frame, N m/rad.
        max_force_n: surge force limit, N.
    """

    k_p: float = 0.5
    k_psi: float = 0.3
    max_force_n: float = 0.75
    name: str = "forward-angle"

    @property
    def gains(self) -> tuple[float, float]:
        """(k_p, k_psi)."""
        return self.k_p, self.k_psi

    def compute(self, state: PlanarState, path: Path) -> tuple[float, float]:
        """Return (F N, T N m) steering base_link to the path's last point."""
        target_x, target_y, _ = path.end_pose
        c, s = math.cos(state.heading_rad), math.sin(state.heading_rad)
        ex, ey = target_x - state.x_m, target_y - state.y_m
        # Target in base_link: R(theta)^T (target - boat).
        d_x, d_y = c * ex + s * ey, -s * ex + c * ey
        force = min(self.max_force_n, self.k_p * max(d_x, 0.0))
        return force, self.k_psi * math.atan2(d_y, d_x)


def _path_following(gains: Sequence[float] | None, simulation_force: bool
                    ) -> PathFollowingController:
    offset = 1.0 if simulation_force else 2.0
    if gains is None:
        return PathFollowingController(force_offset_m=offset)
    if len(gains) != 3:
        raise ControlError(f"path-following takes 3 gains K1,K2,K3; got {len(gains)}")
    return PathFollowingController(k1=gains[0], k2=gains[1], k3=gains[2],
                                   force_offset_m=offset)


def _forward_angle(gains: Sequence[float] | None, simulation_force: bool
                   ) -> ForwardAngleController:
    del simulation_force
    if gains is None:
        return ForwardAngleController()
    if len(gains) != 2:
        raise ControlError(f"forward-angle takes 2 gains k_p,k_psi; got {len(gains)}")
    return ForwardAngleController(k_p=gains[0], k_psi=gains[1])


CONTROLLERS: dict[str, Callable[[Sequence[float] | None, bool], Controller]] = {
    "forward-angle": _forward_angle,
    "path-following": _path_following,
}
"""Controller factories by name: (gains or None, use the simulation force law) -> Controller."""


DOCKING_CONTROLLERS = ("dock",)
"""Controllers built from boat.yaml that gate on the estimate's health (`command`)."""


@dataclass
class HealthGated:
    """One of the thesis's laws in the closed loop: its (F, T) when the estimate is OK.

    The thesis's laws know nothing of estimate health; in the loop (`berth dock-mc`,
    `berth tune`'s baseline row) they get neutral thrust on LOST, as the live runner's
    watchdog would give them, and run unchanged otherwise.
    """

    law: Controller

    @property
    def name(self) -> str:
        """The wrapped law's registry name."""
        return self.law.name

    def reset(self) -> None:
        """Nothing to clear: the thesis's laws hold no state."""

    def compute(self, state: PlanarState, path: Path, t_s: float | None = None,
                health: Health = Health.OK) -> tuple[float, float]:
        """Return the law's (F N, T N m), or (0, 0) when `health` is LOST."""
        del t_s
        if health is Health.LOST:
            return 0.0, 0.0
        return self.law.compute(state, path)


def make_docking_controller(name: str, boat: BoatConfig, period_s: float,
                            gains: Mapping[str, float] | Sequence[float] | None = None,
                            exact_state: bool = False) -> Any:
    """Build a controller for the closed loop: "dock" (control/dockctl.py) or a thesis law.

    The closed-loop simulation, `dock-mc`, `berth tune` and `berth live` all build it here,
    so the boat runs the controller that the Monte Carlo measured.

    Args:
        name: "dock", or a CONTROLLERS name (wrapped in HealthGated).
        boat: the boat (dock's inertia and drag).
        period_s: the control period, s.
        gains: dock: DockGains fields by name, and HoldGains / DriftGains fields as
            "hold.<field>" / "drift.<field>"; a thesis law: its gain tuple.
        exact_state: the state is the simulator's truth (truth in the loop): dock's
            velocity filter, set for an estimator's velocity noise, is off unless `gains`
            sets `drift.velocity_noise_mps`.

    Raises:
        ControlError: unknown name or gain.
    """
    if name == "dock":
        from dataclasses import fields, replace

        from control.dockctl import DockController, DockGains
        from control.drift import DriftGains
        from control.hold import HoldGains

        if isinstance(gains, Sequence):
            raise ControlError("dock takes its gains by name (DockGains fields, "
                               "hold.<HoldGains field>, drift.<DriftGains field>)")
        groups: dict[str, dict[str, float]] = {"": {}, "hold.": {}, "drift.": {}}
        if exact_state:
            groups["drift."]["velocity_noise_mps"] = 0.0
        for key, value in dict(gains or {}).items():
            prefix = next((p for p in ("hold.", "drift.") if key.startswith(p)), "")
            groups[prefix][key[len(prefix):]] = float(value)
        for prefix, cls in (("", DockGains), ("hold.", HoldGains), ("drift.", DriftGains)):
            known = {f.name for f in fields(cls)}
            unknown = sorted(set(groups[prefix]) - known)
            if unknown:
                raise ControlError(
                    f"unknown dock gain(s) {', '.join(prefix + u for u in unknown)}; "
                    f"{cls.__name__} has {', '.join(prefix + k for k in sorted(known))}")
        controller = DockController.for_boat(boat, period_s=period_s,
                                              gains=DockGains(**groups[""]))
        if groups["hold."]:
            controller.hold = replace(controller.hold or HoldGains(), **groups["hold."])
        if groups["drift."]:
            controller.observer.gains = replace(controller.observer.gains, **groups["drift."])
        return controller
    if name in CONTROLLERS:
        if isinstance(gains, Mapping):
            raise ControlError(f"{name} takes its gains as a tuple")
        return HealthGated(make_controller(name, gains))
    raise ControlError(f"unknown docking controller {name!r}; choose one of "
                       f"{', '.join((*DOCKING_CONTROLLERS, *CONTROLLERS))}")


def make_controller(name: str, gains: Sequence[float] | None = None,
                    simulation_force: bool = False) -> Controller:
    """Build the controller registered as `name`.

    Args:
        name: "path-following" or "forward-angle" (the thesis's laws).
        gains: (K1, K2, K3) or (k_p, k_psi); None for the defaults.
        simulation_force: use the thesis's simulation force law 0.75 / (1 + dist).

    Raises:
        ControlError: unknown name, wrong number of gains, or a non-finite gain.
    """
    if name not in CONTROLLERS:
        raise ControlError(f"unknown controller {name!r}; choose one of "
                           f"{', '.join(sorted(CONTROLLERS))}")
    if gains is not None and not all(math.isfinite(g) for g in gains):
        raise ControlError(f"gains must be finite, got {list(gains)}")
    return CONTROLLERS[name](gains, simulation_force)
