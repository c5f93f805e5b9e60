"""Decode bag images: CompressedImage bytes lazily with cv2, raw Image data by encoding."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tags.types import ImageFrame
from tools.bags.errors import ImageDecodeError

__all__ = ["RAW_ENCODINGS", "decode_image", "decode_raw_image"]

# encoding -> (numpy dtype, channels, cv2 conversion to BGR or mono or None).
# ROS bayer_rggb8 is OpenCV's BayerBG (OpenCV names the pattern by the second row), as in
# cv_bridge.
RAW_ENCODINGS: dict[str, tuple[str, int, int | None]] = {
    "mono8": ("u1", 1, None),
    "8UC1": ("u1", 1, None),
    "mono16": ("u2", 1, None),
    "16UC1": ("u2", 1, None),
    "bgr8": ("u1", 3, None),
    "8UC3": ("u1", 3, None),
    "rgb8": ("u1", 3, cv2.COLOR_RGB2BGR),
    "bgra8": ("u1", 4, cv2.COLOR_BGRA2BGR),
    "rgba8": ("u1", 4, cv2.COLOR_RGBA2BGR),
    "bayer_rggb8": ("u1", 1, cv2.COLOR_BayerBG2BGR),
    "bayer_bggr8": ("u1", 1, cv2.COLOR_BayerRG2BGR),
    "bayer_gbrg8": ("u1", 1, cv2.COLOR_BayerGR2BGR),
    "bayer_grbg8": ("u1", 1, cv2.COLOR_BayerGB2BGR),
}
"""The raw sensor_msgs/Image encodings `decode_raw_image` understands."""

_PNG_MAGIC = b"\x89PNG"
# compressed_depth_image_transport prefixes its PNG with a 12-byte config header.
_COMPRESSED_DEPTH_HEADER = 12


def decode_raw_image(
    data: bytes,
    width: int,
    height: int,
    encoding: str,
    step: int,
    is_bigendian: bool = False,
    *,
    where: str = "",
) -> npt.NDArray[Any]:
    """Turn raw sensor_msgs/Image data into pixels: HxW mono or HxWx3 BGR.

    Args:
        data: the message's `data` bytes.
        width, height: image size, px.
        encoding: the ROS encoding (see `RAW_ENCODINGS`).
        step: row length in bytes (may exceed width x pixel size: rows can be padded).
        is_bigendian: byte order of 16-bit data.
        where: topic/time for the error message.

    Returns:
        uint8 pixels (uint16 for mono16/16UC1), BGR for colour encodings.

    Raises:
        ImageDecodeError: unknown encoding, or fewer bytes than height x step.
    """
    if encoding not in RAW_ENCODINGS:
        raise ImageDecodeError(
            f"image {where}: unsupported encoding {encoding!r} "
            f"(supported: {', '.join(RAW_ENCODINGS)})"
        )
    dtype_code, channels, conversion = RAW_ENCODINGS[encoding]
    dtype = np.dtype(dtype_code).newbyteorder(">" if is_bigendian else "<")
    row_bytes = width * channels * dtype.itemsize
    if step < row_bytes or len(data) < height * step:
        raise ImageDecodeError(
            f"image {where}: {len(data)} bytes with step {step} cannot hold "
            f"{width}x{height} {encoding}"
        )
    rows = np.frombuffer(data, dtype=np.uint8, count=height * step).reshape(height, step)
    pixels = rows[:, :row_bytes].copy().view(dtype).astype(dtype.newbyteorder("="))
    shaped = pixels.reshape(height, width, channels) if channels > 1 else pixels
    if conversion is not None:
        shaped = cv2.cvtColor(shaped, conversion)
    return np.ascontiguousarray(shaped)


def decode_image(frame: ImageFrame, *, topic: str = "", grayscale: bool = False
                 ) -> npt.NDArray[Any]:
    """Return a frame's pixels, decoding its compressed bytes if needed.

    Colour JPEG/PNG become HxWx3 BGR, mono stay HxW, 16-bit PNG (compressedDepth too)
    stays uint16; an alpha channel is dropped. Frames are frozen, so the result is not
    cached: decode once per frame.

    Args:
        frame: an ImageFrame from a bag (decoded `image` or compressed `encoded`).
        topic: the bag topic, for the error message.
        grayscale: decode compressed colour images straight to 8-bit mono (the JPEG
            decoder then skips chroma: about half the time; detectors only need luma).

    Returns:
        The pixels.

    Raises:
        ImageDecodeError: the bytes are not a decodable image (names topic and time); a
            replay counts these and skips the frame.
    """
    if frame.image is not None:
        return frame.image
    where = f"on {topic or frame.frame_id or '?'} at {frame.stamp_ns * 1e-9:.9f} s"
    data = frame.encoded
    if not data:
        raise ImageDecodeError(f"image {where}: no pixels and no encoded bytes")
    if data[_COMPRESSED_DEPTH_HEADER:_COMPRESSED_DEPTH_HEADER + 4] == _PNG_MAGIC:
        data = data[_COMPRESSED_DEPTH_HEADER:]
    flag = cv2.IMREAD_GRAYSCALE if grayscale else cv2.IMREAD_UNCHANGED
    try:
        pixels = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flag)
    except cv2.error as err:
        raise ImageDecodeError(f"image {where}: cannot decode {len(data)} bytes") from err
    if pixels is None:
        raise ImageDecodeError(
            f"image {where}: cannot decode {len(data)} bytes (not a JPEG/PNG cv2 reads)"
        )
    if pixels.ndim == 3 and pixels.shape[2] == 4:
        pixels = cv2.cvtColor(pixels, cv2.COLOR_BGRA2BGR)
    return np.asarray(pixels)
