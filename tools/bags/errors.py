"""Exceptions of tools.bags; every one is a `tools.errors.BagError`."""

from __future__ import annotations

from tools.errors import BagError

__all__ = ["BagError", "ImageDecodeError"]


class ImageDecodeError(BagError):
    """An image's bytes cannot be decoded (corrupt JPEG, unknown encoding, short data)."""
