"""Exceptions of the tools (bags, sim, replay, report, live)."""

from __future__ import annotations

from tags.errors import BerthError, ConfigError

__all__ = ["BagError", "BerthError", "ConfigError", "SourceError", "ToolError"]


class ToolError(BerthError):
    """A tool was asked for something it cannot do with the given input."""


class BagError(ToolError):
    """A bag is missing, corrupt, truncated, or lacks the topics asked for."""


class SourceError(ToolError):
    """A data source URI is unknown or cannot be opened."""
