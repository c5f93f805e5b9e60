"""Exceptions of the tags package (and the base class of every berth error)."""

from __future__ import annotations


class BerthError(Exception):
    """Base of every error berth raises for bad input; the CLI prints it as one line."""


class ConfigError(BerthError):
    """A configuration file is missing, malformed or has an invalid field."""

    def __init__(self, path: str, field: str, message: str) -> None:
        self.path = path
        self.field = field
        where = f"{path}: {field}" if field else path
        super().__init__(f"{where}: {message}")


class CameraModelError(BerthError):
    """A camera model is unknown or its parameters do not fit the model."""


class DetectionError(BerthError):
    """An image could not be decoded or a detector could not be built."""


class CalibrationError(BerthError):
    """Camera calibration could not run or did not converge."""
