"""Photometric realism as pure functions: exposure schedule, blur, noise, JPEG.

The shadow bands across tags live in `tools.sim.shadows`.

Everything works on linear radiance (float32, BGR) until `to_uint8` applies the sensor's
tone curve, because shot noise and motion blur are linear-light phenomena. Randomness comes
only from the `numpy.random.Generator` passed in, or from (seed, stamp_ns) for things that
must not depend on the order frames are rendered in (the exposure schedule), so a run and
any re-rendering of part of it give identical images.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from typing import NamedTuple

import cv2
import numpy as np
import numpy.typing as npt

from tags.types import FloatArray, Image
from tools.errors import ToolError

__all__ = [
    "FrameFilter",
    "PhotometricConfig",
    "add_sensor_noise",
    "decode_jpeg",
    "develop_rows",
    "encode_jpeg",
    "exposure_at",
    "frame_filter",
    "has_sensor_noise",
    "motion_blur",
    "optical_blur",
    "sensor_normals",
    "to_uint8",
]

F32Array = npt.NDArray[np.float32]

# Exposure steps are drawn per block of this length and decay with this time constant, s.
_STEP_BLOCK_S = 60.0
_STEP_DECAY_S = 8.0

# Linear values are quantized to 12 bits before the 8-bit tone curve (a sensor's ADC).
_LUT_BITS = 12


@cache
def _tone_lut(gamma: float) -> npt.NDArray[np.uint8]:
    # 12-bit linear -> 8-bit encoded: v = 255 x^(1/gamma).
    return np.round(255.0 * np.linspace(0.0, 1.0, 1 << _LUT_BITS) ** (1.0 / gamma)).astype(
        np.uint8)


@dataclass(frozen=True)
class PhotometricConfig:
    """How the camera turns scene radiance into pixels.

    Attributes:
        exposure_time_s: shutter time, s (sets the motion-blur length).
        exposure_drift: amplitude of the slow auto-exposure wander, in log2 stops.
        exposure_drift_period_s: period of that wander, s.
        exposure_step_rate_hz: mean rate of sudden exposure steps (clouds, auto-exposure
            hunting), 1/s.
        exposure_step_stops: standard deviation of one step, log2 stops.
        full_well_e: electrons collected at linear value 1.0 (sets the shot noise).
        read_noise_e: read noise, electrons RMS.
        vignetting: relative light loss at the edge of the lens field (cos^4-like).
        optical_blur_px: standard deviation of the lens' point-spread function, px.
        shadow_fraction: fraction of tags with a soft shadow edge across them.
        shadow_depth: (min, max) fraction of light a shadow removes.
        shadow_penumbra_m: (min, max) width of the shadow's soft edge, m.
        tone_gamma: the sensor's output gamma (2.2: sRGB-like, as a CSI camera's ISP
            delivers; 1.0: linear). Gamma shifts blurred edges toward the bright side.
        jpeg_quality: quality the bag's CompressedImage frames are encoded with (0-100).
    """

    exposure_time_s: float = 0.012
    exposure_drift: float = 0.35
    exposure_drift_period_s: float = 23.0
    exposure_step_rate_hz: float = 0.04
    exposure_step_stops: float = 0.4
    full_well_e: float = 5000.0
    read_noise_e: float = 6.0
    vignetting: float = 0.35
    optical_blur_px: float = 0.5
    shadow_fraction: float = 0.35
    shadow_depth: tuple[float, float] = (0.35, 0.65)
    shadow_penumbra_m: tuple[float, float] = (0.004, 0.025)
    tone_gamma: float = 2.2
    jpeg_quality: int = 85

    def __post_init__(self) -> None:
        if self.exposure_drift_period_s <= 0:
            raise ToolError("exposure_drift_period_s must be positive")
        if self.exposure_time_s < 0 or self.full_well_e <= 0 or self.read_noise_e < 0:
            raise ToolError("exposure time, full well and read noise must be non-negative")
        if not 0 <= self.jpeg_quality <= 100:
            raise ToolError(f"jpeg_quality must be in [0, 100], got {self.jpeg_quality}")
        if self.tone_gamma <= 0:
            raise ToolError(f"tone_gamma must be positive, got {self.tone_gamma}")
        if not 0.0 <= self.shadow_fraction <= 1.0:
            raise ToolError(f"shadow_fraction must be in [0, 1], got {self.shadow_fraction}")

    @classmethod
    def ideal(cls) -> PhotometricConfig:
        """Return a camera with no drift, steps, shadows, blur, vignetting or noise.

        Shot noise cannot vanish in electrons; a huge full well makes it negligible.
        """
        return cls(exposure_time_s=0.0, exposure_drift=0.0, exposure_step_rate_hz=0.0,
                   full_well_e=1e12, read_noise_e=0.0, vignetting=0.0, optical_blur_px=0.0,
                   shadow_fraction=0.0)


def exposure_at(stamp_ns: int, config: PhotometricConfig, seed: int) -> float:
    """Return the camera's exposure gain at a time: slow drift times occasional steps.

    A pure function of (stamp_ns, seed): frames may be rendered in any order, and the
    cost is the same at any time (stamps from the start of the run or from the epoch).

    Args:
        stamp_ns: frame time, ns (from the start of the run).
        config: the camera.
        seed: run seed.

    Returns:
        Linear gain (1.0 = nominal).
    """
    t_s = stamp_ns * 1e-9
    rng = np.random.default_rng([seed, 0xE4])
    phase = float(rng.uniform(0.0, 2.0 * math.pi))
    # Two incommensurate sines so the wander does not look periodic.
    cycle = 2.0 * math.pi * t_s / config.exposure_drift_period_s
    stops = config.exposure_drift * (0.7 * math.sin(cycle + phase)
                                     + 0.3 * math.sin(cycle / 0.37 + 2.0 * phase))
    if config.exposure_step_rate_hz > 0:
        # Steps form a Poisson process, drawn per fixed block of time from (seed, block)
        # so the cost does not grow with t; each step decays back as auto exposure
        # catches up, so steps older than two blocks no longer matter (e^-7).
        block = math.floor(t_s / _STEP_BLOCK_S)
        for b in (block - 1, block):
            block_rng = np.random.default_rng([seed, 0xE4, b & 0xFFFFFFFFFFFFFFFF])
            count = int(block_rng.poisson(config.exposure_step_rate_hz * _STEP_BLOCK_S))
            times = (b + block_rng.uniform(size=count)) * _STEP_BLOCK_S
            sizes = block_rng.normal(0.0, config.exposure_step_stops, size=count)
            past = times <= t_s
            stops += float(np.sum(sizes[past] * np.exp(-(t_s - times[past]) / _STEP_DECAY_S)))
    return float(2.0**stops)


def optical_blur(image: F32Array, sigma_px: float) -> F32Array:
    """Blur by the lens' point-spread function, a Gaussian of `sigma_px` (0: none).

    Symmetric, so it moves no edge in linear light; the tone curve applied afterwards
    then shifts edges toward the bright side, as in a real camera.
    """
    if sigma_px <= 0:
        return image
    return np.asarray(cv2.GaussianBlur(image, (0, 0), sigma_px), dtype=np.float32)


def motion_blur(image: F32Array, yaw_rate_radps: float, exposure_time_s: float,
                focal_px: float) -> F32Array:
    """Blur horizontally by the image motion a yaw rate causes during the exposure.

    The blur length is |yaw rate| x exposure time x focal length (the image-centre
    angular-to-pixel scale); the kernel is a box with fractional end taps.

    Args:
        image: (H, W, 3) linear image.
        yaw_rate_radps: yaw rate of the camera, rad/s.
        exposure_time_s: shutter time, s.
        focal_px: focal length, px.
    """
    kernel = _motion_kernel(yaw_rate_radps, exposure_time_s, focal_px)
    if kernel is None:
        return image
    out = cv2.filter2D(image, -1, kernel.astype(np.float32).reshape(1, -1),
                       borderType=cv2.BORDER_REPLICATE)
    return np.asarray(out, dtype=np.float32)


def _motion_kernel(yaw_rate_radps: float, exposure_time_s: float,
                   focal_px: float) -> FloatArray | None:
    # A box of |yaw rate| x exposure x focal length px; None below a quarter pixel.
    length_px = abs(yaw_rate_radps) * exposure_time_s * focal_px
    if length_px < 0.25:
        return None
    taps = math.ceil(length_px) | 1  # odd, so the blur stays centred
    kernel = np.ones(taps, dtype=np.float32)
    # Trim both end taps so the kernel's total length is exactly length_px.
    end = 0.5 * (length_px - (taps - 2)) if taps > 1 else 1.0
    if taps > 1:
        kernel[0] = kernel[-1] = max(end, 0.0)
    kernel /= kernel.sum()
    return kernel.astype(np.float64)


class FrameFilter(NamedTuple):
    """One frame's linear filtering: lens PSF, motion blur and exposure gain.

    Attributes:
        psf: the lens' separable Gaussian taps (as `optical_blur`), None for none.
        motion: the horizontal motion-blur taps (as `motion_blur`), None for none.
        gain: exposure gain (linear).
    """

    psf: F32Array | None
    motion: F32Array | None
    gain: float


def frame_filter(config: PhotometricConfig, yaw_rate_radps: float, focal_px: float,
                 gain: float) -> FrameFilter:
    """Return the filtering `optical_blur`, `motion_blur` and a gain would apply.

    Args:
        config: blur sigma and shutter time.
        yaw_rate_radps: camera yaw rate during the exposure, rad/s.
        focal_px: focal length, px.
        gain: exposure gain (linear).
    """
    psf = None
    sigma = config.optical_blur_px
    if sigma > 0:
        # OpenCV's own kernel size for a float image's Gaussian.
        psf = cv2.getGaussianKernel(round(sigma * 4 * 2 + 1) | 1, sigma).reshape(-1)
    motion = _motion_kernel(yaw_rate_radps, config.exposure_time_s, focal_px)
    return FrameFilter(None if psf is None else psf.astype(np.float32),
                       None if motion is None else motion.astype(np.float32), float(gain))


def develop_rows(planes: F32Array, width: int, rows: tuple[int, int], frame: FrameFilter,
                 normals: F32Array | None, config: PhotometricConfig, out: Image) -> None:
    """Turn rows [r0, r1) of linear radiance into 8-bit pixels of `out`, in place.

    Gain and lens blur (the gain folded into the Gaussian's vertical taps), motion blur,
    shot and read noise (as `add_sensor_noise`), tone curve (as `to_uint8`). A band
    reads the blur's reach of rows beyond its own, so bands give the pixels the whole
    frame would and can develop on several threads at once.

    Args:
        planes: (3, H W) linear BGR radiance, one row per channel.
        width: image width, px.
        rows: the band [r0, r1).
        frame: the frame's filtering.
        normals: (H, W 3) standard normals of the whole frame (`sensor_normals`), None
            for a sensor without noise; the band's rows are scaled in place.
        config: full well, read noise, tone curve.
        out: (H, W, 3) uint8 image the band is written into.
    """
    height = planes.shape[1] // width
    r0, r1 = rows
    halo = 0 if frame.psf is None else frame.psf.size // 2
    top, bottom = max(0, r0 - halo), min(height, r1 + halo)
    image = cv2.merge([plane[top * width: bottom * width].reshape(-1, width)
                       for plane in planes])
    if frame.psf is not None:
        image = cv2.sepFilter2D(image, -1, frame.psf, frame.psf * np.float32(frame.gain),
                                borderType=cv2.BORDER_REFLECT_101)
    elif frame.gain != 1.0:
        image *= np.float32(frame.gain)
    image = image[r0 - top: r1 - top]
    if frame.motion is not None:
        image = cv2.filter2D(image, -1, frame.motion.reshape(1, -1),
                             borderType=cv2.BORDER_REPLICATE)
    image = np.ascontiguousarray(image, dtype=np.float32)
    if normals is not None:
        noise = normals[r0:r1].reshape(image.shape)
        # sigma(s) = sqrt(s full_well + read^2) / full_well, in place.
        variance = np.maximum(image, np.float32(0.0))
        variance *= np.float32(1.0 / config.full_well_e)
        variance += np.float32((config.read_noise_e / config.full_well_e) ** 2)
        np.sqrt(variance, out=variance)
        noise *= variance
        image += noise
    scale = np.float32((1 << _LUT_BITS) - 1)
    image *= scale
    image += np.float32(0.5)
    np.clip(image, 0, scale, out=image)
    # A plain take then a copy: `take` into `out` goes through a buffer (about 1.6x the
    # cost of both).
    out[r0:r1] = np.take(_tone_lut(float(config.tone_gamma)), image.astype(np.uint16))


def add_sensor_noise(image: F32Array, rng: np.random.Generator,
                     config: PhotometricConfig) -> F32Array:
    """Add shot and read noise in linear space (Gaussian approximation of Poisson).

    sigma(s) = sqrt(s * full_well + read^2) / full_well for linear signal s.

    Args:
        image: (H, W, 3) linear image (1.0 = full well).
        rng: randomness.
        config: full well and read noise.
    """
    if not has_sensor_noise(config):
        return image
    variance = np.maximum(image, 0.0) * np.float32(1.0 / config.full_well_e)
    variance += np.float32((config.read_noise_e / config.full_well_e) ** 2)
    noise = sensor_normals(int(rng.integers(0, 2**31 - 1)), image.shape[0], image.size)
    noise = noise.reshape(image.shape)
    noise *= np.sqrt(variance)
    noise += image
    return noise


def has_sensor_noise(config: PhotometricConfig) -> bool:
    """Return False for a sensor whose noise is negligible (`PhotometricConfig.ideal`)."""
    return not (config.full_well_e >= 1e11 and config.read_noise_e == 0)


def sensor_normals(seed: int, rows: int, count: int) -> F32Array:
    """Return (rows, count / rows) standard normals, a pure function of `seed`.

    OpenCV's generator draws normals 3x faster than numpy's; it is thread-local, so
    seeding it right before use, on the same thread, keeps the result a function of the
    seed alone. One row per image row: OpenCV treats a 3-channel array's std per channel.
    """
    normals = np.empty((rows, count // rows), dtype=np.float32)
    cv2.setRNGSeed(int(seed))
    cv2.randn(normals, 0.0, 1.0)
    return normals


def to_uint8(image: F32Array, gamma: float = 2.2) -> Image:
    """Apply the sensor's tone curve (x^(1/gamma)) and quantize to 8 bits, clipping."""
    scale = np.float32((1 << _LUT_BITS) - 1)
    index = np.clip(image * scale + 0.5, 0, scale).astype(np.uint16)
    return np.asarray(_tone_lut(float(gamma))[index], dtype=np.uint8)


def encode_jpeg(image: Image, quality: int = 85) -> bytes:
    """Encode a BGR (or mono) uint8 image as JPEG bytes, as a CompressedImage carries.

    Raises:
        ToolError: if OpenCV cannot encode the image.
    """
    ok, buffer = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ToolError(f"cannot JPEG-encode an image of shape {image.shape}")
    return bytes(buffer.tobytes())


def decode_jpeg(data: bytes) -> Image:
    """Decode JPEG bytes to a BGR uint8 image.

    Raises:
        ToolError: if the bytes are not an image.
    """
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise ToolError("bytes are not a decodable image")
    return np.asarray(image, dtype=np.uint8)
