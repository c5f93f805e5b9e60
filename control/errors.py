"""Exceptions of the control package."""

from __future__ import annotations

from tags.errors import BerthError, ConfigError

__all__ = ["ConfigError", "ControlError", "VehicleLinkError"]


class ControlError(BerthError):
    """A controller or simulation was given an impossible request."""


class VehicleLinkError(BerthError):
    """The MAVLink vehicle link failed (no heartbeat, refused command, bad URI)."""
