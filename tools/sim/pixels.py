"""The camera's pixels as a ray bundle: everything about them that is fixed per lens.

A frame costs one pass over every pixel, so whatever does not change with the boat's pose
is computed once here: each pixel's unit ray in the optical frame and its change across
the pixel (for sub-pixel rays), the vignetting, the split of the frame into row chunks
small enough that a chunk's temporaries stay in cache (and that worker threads take in
turns), and the sub-pixel sample patterns. Per frame the renderer rotates the rays into
the map, and after the primary pass asks `edge_pixels` which pixels straddle an edge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
import numpy.typing as npt

from tags.camera import CameraModel
from tools.sim.rays import LensField, pixel_grid, unproject_pixels

__all__ = ["EdgePixels", "PixelRays", "edge_pixels", "pixel_rays", "rotate",
           "subpixel_offsets"]

F32Array = npt.NDArray[np.float32]
I64Array = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

# Pixels per chunk of the primary pass: ~20 float32 temporaries of this length fit in a
# core's L2 cache, and 15 chunks at 720p keep two threads evenly loaded.
_CHUNK_PIXELS = 1 << 16
# Pixel labels (see `edge_pixels`): materials below, tag i at 16 + 2 i + white.
TAG_LABEL_BASE = 16


@dataclass(frozen=True)
class PixelRays:
    """Every pixel's ray through the lens, in the optical frame, row-major.

    Attributes:
        width, height: image size, px.
        rays_cam: (3, H W) unit rays, one row per component. Pixels outside the lens
            field look straight up the image (-y), a ray that costs least to shade.
        drays_du, drays_dv: (3, H W) change of the (unnormalised) ray over one pixel in
            u and in v (0 outside the field).
        valid: (H W,) True inside the lens field.
        vignette: (H W,) relative illumination, 0 outside the field.
    """

    width: int
    height: int
    rays_cam: F32Array
    drays_du: F32Array
    drays_dv: F32Array
    valid: BoolArray
    vignette: F32Array

    def chunks(self, pixels: int = _CHUNK_PIXELS) -> list[tuple[int, int]]:
        """Return [start, stop) pixel ranges of whole rows, about `pixels` each."""
        rows = max(1, pixels // self.width)
        return [(r * self.width, min(r + rows, self.height) * self.width)
                for r in range(0, self.height, rows)]

    def sub_rays(self, pixels: I64Array, du: F32Array, dv: F32Array) -> F32Array:
        """Return (3, P K) unit rays through K sub-pixel offsets of each of P pixels.

        Sub-ray r(du, dv) = r + du dr/du + dv dr/dv, normalised: a first-order expansion
        about the pixel centre (the lens' second derivative over half a pixel moves a
        ray by < 1e-3 px).
        """
        # Row by row (a gather per component, then a (P, K) broadcast): a (3, P) gather
        # costs 3-4x as much. Per component r + du dr/du + dv dr/dv, summed in that order.
        sub = np.empty((3, pixels.size * du.size), dtype=np.float32)
        for component in range(3):
            total = sub[component].reshape(pixels.size, du.size)
            np.multiply(self.drays_du[component].take(pixels)[:, None], du[None, :], out=total)
            total += self.rays_cam[component].take(pixels)[:, None]
            total += self.drays_dv[component].take(pixels)[:, None] * dv[None, :]
        sub /= np.sqrt(sub[0] * sub[0] + sub[1] * sub[1] + sub[2] * sub[2])
        return sub


def pixel_rays(camera: CameraModel, field: LensField, vignetting: float) -> PixelRays:
    """Unproject every pixel through the lens once.

    Args:
        camera: the lens, at its own resolution.
        field: its usable field (pixels beyond are black).
        vignetting: relative light loss at the rim of the field (cos^4-like falloff).
    """
    width, height = camera.size
    pixels = pixel_grid(width, height).reshape(-1, 2).astype(np.float64)
    rays, valid = unproject_pixels(camera, pixels, field)
    rays[~valid] = (0.0, -1.0, 0.0)
    derivatives = []
    for step in ((0.5, 0.0), (0.0, 0.5)):
        plus, ok_plus = unproject_pixels(camera, pixels + step, field)
        minus, ok_minus = unproject_pixels(camera, pixels - step, field)
        derivative = plus - minus
        derivative[~(ok_plus & ok_minus & valid)] = 0.0
        derivatives.append(np.ascontiguousarray(derivative.T, dtype=np.float32))
    rays_cam = np.ascontiguousarray(rays.T, dtype=np.float32)
    # Natural fisheye falloff, strongest at the rim of the field.
    theta = np.arccos(np.clip(rays_cam[2], -1.0, 1.0))
    falloff = 1.0 - vignetting * (theta / field.max_theta_rad) ** 2
    vignette = np.where(valid, np.clip(falloff, 0.0, 1.0), 0.0).astype(np.float32)
    return PixelRays(width, height, rays_cam, derivatives[0], derivatives[1], valid, vignette)


def rotate(R: F32Array, v: F32Array) -> F32Array:
    """Return R v for (3, N) component rows, in float32.

    Nine row operations accumulated in place (no (N, 3) matmul, no temporaries).
    """
    out = np.empty_like(v)
    scratch = np.empty_like(v[0])
    for i in range(3):
        row = out[i]
        np.multiply(v[0], R[i, 0], out=row)
        np.multiply(v[1], R[i, 1], out=scratch)
        row += scratch
        np.multiply(v[2], R[i, 2], out=scratch)
        row += scratch
    return out


def subpixel_offsets(count: int) -> tuple[F32Array, F32Array]:
    """Return count x count multi-jittered offsets in (-0.5, 0.5) px (du, dv).

    Chiu, Shirley and Wang (1994): stratified in the coarse grid, and every sample in its
    own one of count^2 columns and rows, so edges along the pixel grid resolve to
    1/count^2 px, not 1/count.
    """
    i, j = np.meshgrid(np.arange(count), np.arange(count), indexing="ij")
    du = (i + (j + 0.5) / count) / count - 0.5
    dv = (j + (i + 0.5) / count) / count - 0.5
    return du.reshape(-1).astype(np.float32), dv.reshape(-1).astype(np.float32)


class EdgePixels(NamedTuple):
    """Pixels to supersample, as flat indices, by what lies around them.

    Attributes:
        tag_cells: on cell edges inside one tag (every neighbour sees that tag), so
            every sub-ray lands on the tag's plane.
        tag_outline: other pixels on an edge next to a tag.
        silhouettes: edges away from tags (looks only).
    """

    tag_cells: I64Array
    tag_outline: I64Array
    silhouettes: I64Array


def edge_pixels(labels: npt.NDArray[np.int16]) -> EdgePixels:
    """Find the pixels whose 3x3 neighbourhood sees more than one thing.

    Args:
        labels: (H, W) what each pixel centre sees: -1 outside the field, a `Material`
            value, or 16 + 2 tag index + white on a tag.
    """
    # The 3x3 max and min differ on an edge (OpenCV's morphology runs in SIMD).
    kernel = np.ones((3, 3), dtype=np.uint8)
    high = cv2.dilate(labels, kernel)
    low = cv2.erode(labels, kernel)
    edge = (high != low) & (labels >= 0)
    near_tag = high >= TAG_LABEL_BASE
    # Min and max in one tag's pair of labels: all nine pixels see that tag.
    one_tag = (low >= TAG_LABEL_BASE) & ((high >> 1) == (low >> 1))
    cells = edge & one_tag
    return EdgePixels(np.flatnonzero(cells), np.flatnonzero(edge & near_tag & ~one_tag),
                      np.flatnonzero(edge & ~near_tag))


def chunk_count(total: int, per_chunk: int) -> int:
    """Return how many pieces of at most `per_chunk` items `total` items need."""
    return max(1, math.ceil(total / per_chunk))
