"""Light and lens effects of the overhead drone frames: cloud shadows, blur, vignette, noise.

Pure functions on images and the frame's map -> pixel homography; `tools.sim.overhead`
composes them.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from tags.types import FloatArray

__all__ = ["add_glare", "motion_blur", "noise_bank", "shadow_field", "vignette"]


@functools.lru_cache(maxsize=4)
def _cloud_waves(seed: int) -> tuple[FloatArray, FloatArray]:
    """Wave vectors (rad/m, (6, 2)) and phases of the seeded cloud-shadow field."""
    rng = np.random.default_rng(seed)
    wavelength = rng.uniform(1.5, 4.0, 6)
    direction = rng.uniform(0.0, math.pi, 6)
    k = (2.0 * math.pi / wavelength)[:, None] * np.column_stack([np.cos(direction),
                                                                  np.sin(direction)])
    return k, rng.uniform(0.0, 2.0 * math.pi, 6)


def shadow_field(H_px_map: FloatArray, stamp_ns: int, size_px: tuple[int, int],
                 depth: float, wind_mps: float, seed: int, step_px: int = 8) -> np.ndarray:
    """Return the (h, w) light factor of the cloud shadows on the ground at this frame.

    The field lives in map coordinates (shadows lie on the ground and move with the wind,
    not with the drone): a sum of six seeded plane waves, soft-thresholded into patches,
    evaluated every `step_px` pixels and interpolated (shadows have no sharp edges).

    Args:
        H_px_map: the water plane's map (x, y, 1) -> pixel homography.
        stamp_ns: frame time, ns.
        size_px: (width, height).
        depth: light lost in the darkest shadow, 0-1.
        wind_mps: drift speed along map +x rotated by 30 deg, m/s.
        seed: shape seed.
        step_px: evaluation spacing, px.
    """
    w, h = size_px
    us, vs = np.meshgrid(np.arange(0, w + step_px, step_px, dtype=float),
                         np.arange(0, h + step_px, step_px, dtype=float))
    pixels = np.stack([us, vs], axis=-1).reshape(-1, 1, 2)
    xy = cv2.perspectiveTransform(pixels, np.linalg.inv(H_px_map)).reshape((*us.shape, 2))
    t_s = stamp_ns * 1e-9
    wind = wind_mps * np.array([math.cos(math.pi / 6), math.sin(math.pi / 6)])
    k, phases = _cloud_waves(seed)
    field = np.mean(np.sin((xy - wind * t_s) @ k.T + phases), axis=-1)
    patch = np.clip((field - 0.05) / 0.3, 0.0, 1.0)
    patch = patch * patch * (3.0 - 2.0 * patch)  # smoothstep: soft shadow edges
    coarse = (1.0 - depth * patch).astype(np.float32)
    fine = cv2.resize(coarse, (coarse.shape[1] * step_px, coarse.shape[0] * step_px),
                      interpolation=cv2.INTER_LINEAR)
    out: np.ndarray = fine[:h, :w]
    return out


def motion_blur(image: np.ndarray, length_px: float, angle_rad: float) -> np.ndarray:
    """Return the image smeared along `angle_rad` by a line kernel `length_px` long."""
    size = 2 * math.ceil(0.5 * length_px) + 1
    kernel = np.zeros((size, size), dtype=np.float32)
    c = 0.5 * (size - 1)
    dx, dy = 0.5 * length_px * math.cos(angle_rad), 0.5 * length_px * math.sin(angle_rad)
    cv2.line(kernel, (round((c - dx) * 16), round((c - dy) * 16)),
             (round((c + dx) * 16), round((c + dy) * 16)), 1.0, 1, cv2.LINE_AA, 4)
    kernel /= float(kernel.sum())
    out: np.ndarray = cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REPLICATE)
    return out


@functools.lru_cache(maxsize=2)
def vignette(width: int, height: int) -> np.ndarray:
    """Return the (h, w) light fall-off toward the image corners."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    out: np.ndarray = (1.0 - 0.25 * (((xx - width / 2) / (width / 2)) ** 2
                                     + ((yy - height / 2) / (height / 2)) ** 2))
    return out.astype(np.float32)


@functools.lru_cache(maxsize=2)
def noise_bank(width: int, height: int, count: int = 6, std: float = 3.0
               ) -> tuple[np.ndarray, ...]:
    """Return a few seeded sensor-noise frames (a frame picks one: cheap and still random)."""
    rng = np.random.default_rng(20211220)
    return tuple(rng.standard_normal((height, width, 1), dtype=np.float32) * np.float32(std)
                 for _ in range(count))


def add_glare(out: np.ndarray, u_px: float, v_px: float, sigma_px: float, peak: float
              ) -> None:
    """Add a Gaussian glare spot in place, only over the window where it is visible."""
    h, w = out.shape[:2]
    reach = 3.0 * sigma_px
    u0, u1 = max(0, int(u_px - reach)), min(w, int(u_px + reach) + 1)
    v0, v1 = max(0, int(v_px - reach)), min(h, int(v_px + reach) + 1)
    if u0 >= u1 or v0 >= v1:
        return
    yy, xx = np.mgrid[v0:v1, u0:u1].astype(np.float32)
    spot = peak * np.exp(-((xx - u_px) ** 2 + (yy - v_px) ** 2) / np.float32(sigma_px**2))
    out[v0:v1, u0:u1] += spot[:, :, None]
