"""Surface shading of ray hits: materials, sun and sky light, water ripples.

Outputs linear BGR radiance (float32) where a sunlit white card at normal incidence is
about 1.0 at nominal exposure; the photometric module turns it into pixels.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import cv2
import numpy as np
import numpy.typing as npt

from tools.sim.photometric import ShadowStrip, shadow_factor
from tools.sim.scene import Hits, Material

__all__ = ["LightingConfig", "SurfaceTextures", "make_textures", "shade"]

F32Array = npt.NDArray[np.float32]

# Albedos (B, G, R), linear.
_WALL_BGR = np.array([0.60, 0.63, 0.66], dtype=np.float32)
_DECK_BGR = np.array([0.42, 0.46, 0.50], dtype=np.float32)
_DOCK_BGR = np.array([0.16, 0.30, 0.48], dtype=np.float32)
_WATER_BGR = np.array([0.075, 0.065, 0.02], dtype=np.float32)
_PAPER_WHITE = np.array([0.80, 0.80, 0.78], dtype=np.float32)
_INK_BLACK = np.array([0.035, 0.035, 0.035], dtype=np.float32)
_SKY_BGR = np.array([1.05, 0.95, 0.85], dtype=np.float32)
# Fresnel reflectance of water at normal incidence (n = 1.33).
_WATER_F0 = 0.02


@dataclass(frozen=True)
class LightingConfig:
    """Sun, sky and scene-wide illumination gradient.

    Attributes:
        sun_azimuth_rad: direction the sun is in, from map +x CCW, rad.
        sun_elevation_rad: sun height above the horizon, rad.
        sun_irradiance: direct light on a surface facing the sun (linear units).
        sky_irradiance: diffuse light every surface gets.
        gradient_per_m: relative change of illumination per metre across the pool.
        gradient_azimuth_rad: direction in which illumination grows, rad.
        ripple_slope: RMS slope of the water's ripples (sets how much glints spread).
        sun_glint: strength of the sun's specular highlight on the water.
        sun_shadows: cast a shadow ray per lit pixel (walls and dock shade the water).
    """

    sun_azimuth_rad: float = 2.2
    sun_elevation_rad: float = 0.75
    sun_irradiance: float = 0.75
    sky_irradiance: float = 0.35
    gradient_per_m: float = 0.10
    gradient_azimuth_rad: float = 0.6
    ripple_slope: float = 0.06
    sun_glint: float = 6.0
    sun_shadows: bool = True

    @property
    def sun_direction_map(self) -> F32Array:
        """Unit vector toward the sun, map frame."""
        c = math.cos(self.sun_elevation_rad)
        return np.array([c * math.cos(self.sun_azimuth_rad), c * math.sin(self.sun_azimuth_rad),
                         math.sin(self.sun_elevation_rad)], dtype=np.float32)


@dataclass(frozen=True)
class SurfaceTextures:
    """Static procedural textures (tileable value noise) and ripple waves.

    Attributes:
        noise: (S, S) float32 multi-octave noise, mean 0, roughly unit variance.
        texels_per_m: texture density on surfaces.
        waves: (K, 4) water waves: kx, ky (rad/m), angular frequency (rad/s), phase.
    """

    noise: F32Array
    texels_per_m: float
    waves: F32Array


def make_textures(rng: np.random.Generator, size: int = 1024) -> SurfaceTextures:
    """Build the seeded textures: noise summed over octaves, and a few ripple waves."""
    noise = np.zeros((size, size), dtype=np.float32)
    for octave, cells in enumerate((8, 32, 128, 512)):
        grid = rng.standard_normal((cells, cells)).astype(np.float32)
        # Wrap a border so the bilinear upsampling tiles seamlessly.
        tiled = np.pad(grid, 1, mode="wrap")
        up = cv2.resize(tiled, (size * (cells + 2) // cells,) * 2, interpolation=cv2.INTER_CUBIC)
        pad = size // cells
        noise += up[pad: pad + size, pad: pad + size] * (0.6 ** octave)
    noise /= float(noise.std())
    k = rng.uniform(8.0, 25.0, size=5)
    heading = rng.uniform(0.0, 2 * math.pi, size=5)
    # Deep-water capillary-gravity dispersion: omega^2 = g k + (sigma/rho) k^3.
    omega = np.sqrt(9.81 * k + 7.3e-5 * k**3)
    waves = np.column_stack([k * np.cos(heading), k * np.sin(heading), omega,
                             rng.uniform(0, 2 * math.pi, size=5)]).astype(np.float32)
    return SurfaceTextures(noise, 200.0, waves)


def _sample(textures: SurfaceTextures, a_m: F32Array, b_m: F32Array, stretch: float = 1.0
            ) -> F32Array:
    size = textures.noise.shape[0]
    i = (a_m * textures.texels_per_m).astype(np.int64) % size
    j = (b_m * (textures.texels_per_m / stretch)).astype(np.int64) % size
    return textures.noise[j, i]


def _planar_coords(points: F32Array, normals: F32Array) -> tuple[F32Array, F32Array]:
    # Texture coordinates from the two map axes spanning the face (dominant normal axis).
    axis = np.argmax(np.abs(normals), axis=1)
    a = np.where(axis == 0, points[:, 1], points[:, 0])
    b = np.where(axis == 2, points[:, 1], points[:, 2])
    return a, b


def _sky(directions: F32Array) -> F32Array:
    up = np.clip(directions[:, 2], -0.2, 1.0)
    return _SKY_BGR[None, :] * (0.75 + 0.45 * up)[:, None]


def shade(
    hits: Hits,
    origins_map: F32Array,
    directions_map: F32Array,
    stamp_ns: int,
    lighting: LightingConfig,
    textures: SurfaceTextures,
    shadows: tuple[ShadowStrip, ...],
    sun_visible: npt.NDArray[np.bool_] | None = None,
) -> F32Array:
    """Return the radiance (N, 3) BGR linear reaching each ray's origin.

    Args:
        hits: what each ray hit.
        origins_map: (N, 3) or (3,) ray origins, m.
        directions_map: (N, 3) unit ray directions.
        stamp_ns: time, ns (the water ripples move).
        lighting: sun and sky.
        textures: surface textures and waves.
        shadows: soft shadow bands on tag surfaces.
        sun_visible: optional (N,) False where a shadow ray found the sun blocked.
    """
    n = directions_map.shape[0]
    out = np.empty((n, 3), dtype=np.float32)
    miss = hits.material == Material.NONE
    out[miss] = _sky(directions_map[miss])
    rows = np.nonzero(~miss)[0]
    if rows.size == 0:
        return out
    origins = np.broadcast_to(origins_map, (n, 3))[rows]
    dirs = directions_map[rows]
    points = origins + hits.t_m[rows, None] * dirs
    normals = hits.normal_map[rows]
    material = hits.material[rows]
    sun = lighting.sun_direction_map
    cos_sun = np.maximum(normals @ sun, 0.0)
    if sun_visible is not None:
        cos_sun = cos_sun * sun_visible[rows]
    # Illumination grows along one map direction (sun from one side, far trees, ...).
    g_dir = np.array([math.cos(lighting.gradient_azimuth_rad),
                      math.sin(lighting.gradient_azimuth_rad)], dtype=np.float32)
    gradient = np.clip(1.0 + lighting.gradient_per_m * (points[:, :2] @ g_dir), 0.4, 1.8)
    irradiance = (lighting.sky_irradiance + lighting.sun_irradiance * cos_sun) * gradient
    if shadows:
        irradiance *= shadow_factor(points, normals, shadows)
    albedo = np.empty((rows.size, 3), dtype=np.float32)
    a, b = _planar_coords(points, normals)
    for mat, base, contrast, stretch in ((Material.WALL, _WALL_BGR, 0.07, 1.0),
                                         (Material.DECK, _DECK_BGR, 0.10, 1.0),
                                         (Material.DOCK, _DOCK_BGR, 0.15, 25.0)):
        sel = material == mat
        if np.any(sel):
            tex = _sample(textures, a[sel], b[sel], stretch)
            albedo[sel] = base[None, :] * (1.0 + contrast * tex)[:, None]
    tag = material == Material.TAG
    if np.any(tag):
        albedo[tag] = np.where(hits.white[rows[tag], None], _PAPER_WHITE, _INK_BLACK)
    water = material == Material.WATER
    radiance = albedo * irradiance[:, None]
    if np.any(water):
        radiance[water] = _water(points[water], dirs[water], stamp_ns, lighting, textures,
                                 irradiance[water], cos_sun[water] > 0)
    out[rows] = radiance
    return out


def _water(points: F32Array, dirs: F32Array, stamp_ns: int, lighting: LightingConfig,
           textures: SurfaceTextures, irradiance: F32Array,
           sunlit: npt.NDArray[np.bool_]) -> F32Array:
    t_s = np.float32((stamp_ns % 3_600_000_000_000) * 1e-9)
    waves = textures.waves
    # Ripple height h = sum a_i sin(k_i . p - w_i t + phi_i) with a_i k_i = slope scale;
    # the surface normal is (-dh/dx, -dh/dy, 1) normalised.
    slope = np.float32(lighting.ripple_slope / math.sqrt(0.5 * len(waves)))
    hx = np.zeros(points.shape[0], dtype=np.float32)
    hy = np.zeros_like(hx)
    for kx, ky, omega, phase in waves:
        c = np.cos(kx * points[:, 0] + ky * points[:, 1] - omega * t_s + phase)
        k = math.hypot(float(kx), float(ky))
        hx += c * (slope * kx / k)
        hy += c * (slope * ky / k)
    normal = np.column_stack([-hx, -hy, np.ones_like(hx)])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    cos_view = np.clip(-np.einsum("ij,ij->i", dirs, normal), 0.0, 1.0)
    reflected = dirs + 2.0 * cos_view[:, None] * normal
    # Schlick: F = F0 + (1 - F0)(1 - cos)^5.
    fresnel = _WATER_F0 + (1.0 - _WATER_F0) * (1.0 - cos_view) ** 5
    # Low-frequency colour variation (depth, algae) over metres.
    tint = 1.0 + 0.25 * _sample(textures, points[:, 0] * 0.05, points[:, 1] * 0.05)
    body = _WATER_BGR[None, :] * (tint * irradiance)[:, None]
    sky = _sky(reflected) * 0.8
    glint = np.maximum(reflected @ lighting.sun_direction_map, 0.0) ** 300 * lighting.sun_glint
    glint *= sunlit
    return (1.0 - fresnel)[:, None] * body + fresnel[:, None] * (sky + glint[:, None])
