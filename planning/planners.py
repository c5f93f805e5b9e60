"""Planner protocol and the registry the CLI chooses planners from by name."""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from planning.apf import ApfPlanner
from planning.errors import PlanningError
from planning.grid import GridPlanner
from planning.path import Path
from planning.wavefront import WavefrontPlanner
from planning.world import WorldConfig

__all__ = ["PLANNERS", "Planner", "make_planner", "plan_path"]


class Planner(Protocol):
    """Anything that plans a path from a start pose to the docked pose (0, 0, pi)."""

    @property
    def name(self) -> str:
        """The registry name."""
        ...

    def plan(self, start_x_m: float, start_y_m: float, start_heading_rad: float = ...
             ) -> Path:
        """Return a path from the start to the dock (raise PlanningFailedError if none)."""
        ...


PLANNERS: dict[str, Callable[[WorldConfig], Planner]] = {
    "apf": ApfPlanner,
    "grid": GridPlanner,
    "wavefront": WavefrontPlanner,
}
"""Planner factories by name; each takes the world."""


def make_planner(name: str, world: WorldConfig) -> Planner:
    """Build the planner registered as `name`.

    Raises:
        PlanningError: if no planner has that name.
    """
    try:
        factory = PLANNERS[name]
    except KeyError as exc:
        raise PlanningError(f"unknown planner {name!r}; choose one of "
                            f"{', '.join(sorted(PLANNERS))}") from exc
    return factory(world)


def plan_path(world: WorldConfig, start_xy_heading: tuple[float, float, float],
              planner: str = "apf") -> Path:
    """Plan a docking path from (x m, y m, heading rad) with the named planner.

    Raises:
        PlanningError: bad start or unknown planner.
        PlanningFailedError: the planner could not reach the dock.
    """
    x, y, heading = start_xy_heading
    return make_planner(planner, world).plan(x, y, heading)
