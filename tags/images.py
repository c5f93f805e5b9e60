"""Images from files: decoding to 8-bit grey with an error that names the file."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from tags.errors import DetectionError
from tags.types import Image

__all__ = ["load_image_gray", "to_gray"]


def load_image_gray(path: str | Path) -> Image:
    """Read an image file as 8-bit grey.

    Raises:
        DetectionError: naming the file if it is missing or cannot be decoded.
    """
    data = np.fromfile(str(path), dtype=np.uint8) if Path(path).is_file() else None
    if data is None:
        raise DetectionError(f"{path}: no such image file")
    if data.size == 0:
        # OpenCV asserts (a C++ traceback) on an empty buffer instead of returning None.
        raise DetectionError(f"{path}: empty file (0 bytes), not an image")
    try:
        image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
    except cv2.error as exc:
        raise DetectionError(f"{path}: cannot decode image ({data.size} bytes)") from exc
    if image is None:
        raise DetectionError(f"{path}: cannot decode image ({data.size} bytes; not a "
                             "JPEG/PNG OpenCV can read, or cut off)")
    return np.asarray(image)


def to_gray(image: Image) -> Image:
    """Return an 8-bit grey image (BGR converted, grey made contiguous)."""
    if image.ndim == 3:
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    return np.ascontiguousarray(image)
