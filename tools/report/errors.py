"""Exceptions of the report tools."""

from __future__ import annotations

from tools.errors import ToolError

__all__ = ["ReportError"]


class ReportError(ToolError):
    """A run directory cannot be read or a report cannot be written."""
