"""Exceptions of the planning package."""

from __future__ import annotations

from tags.errors import BerthError, ConfigError

__all__ = ["ConfigError", "PlanningError", "PlanningFailedError"]


class PlanningError(BerthError):
    """A planner was given an impossible request (start outside the pool, bad path)."""


class PlanningFailedError(PlanningError):
    """A planner ran but could not reach the goal (e.g. trapped in a local minimum)."""
