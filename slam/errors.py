"""Exceptions of the slam package."""

from __future__ import annotations

from tags.errors import BerthError

__all__ = ["EstimatorError", "TrajectoryError"]


class EstimatorError(BerthError):
    """The estimator cannot start or continue (no usable observations, bad setting)."""


class TrajectoryError(BerthError):
    """A trajectory file is malformed, or two trajectories cannot be compared."""
