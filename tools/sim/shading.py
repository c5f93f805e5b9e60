"""Surface shading of ray hits: materials, sun and sky light, water ripples.

Outputs linear BGR radiance (float32) where a sunlit white card at normal incidence is
about 1.0 at nominal exposure; the photometric module turns it into pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tools.sim.scene import Hits, Material
from tools.sim.shadows import ShadowBands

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
        sun_shadows: cast a shadow ray per lit pixel so walls and dock shade the water
            (costs about a third more per frame).
    """

    sun_azimuth_rad: float = 2.2
    sun_elevation_rad: float = 0.75
    sun_irradiance: float = 0.75
    sky_irradiance: float = 0.35
    gradient_per_m: float = 0.10
    gradient_azimuth_rad: float = 0.6
    ripple_slope: float = 0.06
    sun_glint: float = 6.0
    sun_shadows: bool = False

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
    k = rng.uniform(8.0, 25.0, size=3)
    heading = rng.uniform(0.0, 2 * math.pi, size=3)
    # Deep-water capillary-gravity dispersion: omega^2 = g k + (sigma/rho) k^3.
    omega = np.sqrt(9.81 * k + 7.3e-5 * k**3)
    waves = np.column_stack([k * np.cos(heading), k * np.sin(heading), omega,
                             rng.uniform(0, 2 * math.pi, size=3)]).astype(np.float32)
    return SurfaceTextures(noise, 200.0, waves)


def _sample(textures: SurfaceTextures, a_m: F32Array, b_m: F32Array) -> F32Array:
    # Nearest texel; the texture is a power of two wide so wrapping is a bit mask.
    # One flat `take` (row j, column i): a 2-index gather costs twice as much.
    side = textures.noise.shape[0]
    i = (a_m * np.float32(textures.texels_per_m)).astype(np.int32)
    i &= side - 1
    j = (b_m * np.float32(textures.texels_per_m)).astype(np.int32)
    j &= side - 1
    j *= side
    j += i
    return np.asarray(textures.noise.reshape(-1).take(j), dtype=np.float32)


def _sky_level(up: npt.NDArray[np.floating[Any]]) -> F32Array:
    # Brighter toward the zenith; below the horizon (only seen in reflections) dimmer.
    level: F32Array = np.clip(up, -0.2, 1.0).astype(np.float32, copy=False)
    level *= np.float32(0.45)
    level += np.float32(0.75)
    return level


# Palette rows for solid surfaces (index = _SOLID_CODE[material] + white for tags).
_PALETTE = np.stack([_WALL_BGR, _DECK_BGR, _DOCK_BGR, _INK_BLACK, _PAPER_WHITE], axis=1)
_SOLID_CODE = np.zeros(len(Material), dtype=np.int8)
_SOLID_CODE[[Material.WALL, Material.DECK, Material.DOCK, Material.TAG]] = [0, 1, 2, 3]
# Texture contrast and the stretch of the texture's second axis (wood grain) per material.
_CONTRAST = np.zeros(len(Material), dtype=np.float32)
_CONTRAST[[Material.WALL, Material.DECK, Material.DOCK]] = [0.07, 0.10, 0.15]
_STRETCH = np.ones(len(Material), dtype=np.float32)
_STRETCH[Material.DOCK] = 1.0 / 25.0


def shade(
    hits: Hits,
    origin_map: F32Array,
    directions_map: F32Array,
    stamp_ns: int,
    lighting: LightingConfig,
    textures: SurfaceTextures,
    shadows: ShadowBands,
    sun_visible: npt.NDArray[np.bool_] | None = None,
) -> F32Array:
    """Return the radiance reaching the camera along each ray, (3, N) BGR linear.

    Args:
        hits: what each ray hit.
        origin_map: (3,) the common ray origin (the camera centre), m.
        directions_map: (3, N) unit ray directions, one row per component.
        stamp_ns: time, ns (the water ripples move).
        lighting: sun and sky.
        textures: surface textures and waves.
        shadows: soft shadow bands on tag surfaces.
        sun_visible: optional (N,) False where a shadow ray found the sun blocked.
    """
    material = hits.material
    out = np.empty((3, material.size), dtype=np.float32)
    ox, oy, oz = (np.float32(v) for v in np.asarray(origin_map).reshape(3))
    dz = directions_map[2]
    sun = lighting.sun_direction_map
    gx = np.float32(lighting.gradient_per_m * math.cos(lighting.gradient_azimuth_rad))
    gy = np.float32(lighting.gradient_per_m * math.sin(lighting.gradient_azimuth_rad))
    solid = np.flatnonzero(material > Material.WATER)
    if solid.size == material.size:
        # Only surfaces (a batch of tag samples): no sky, no gathers, no scatters.
        return _shade_solid(hits, None, (ox, oy, oz), directions_map, lighting, textures,
                            shadows, sun_visible, out)
    # Sky behind every ray first (cheaper than picking the misses out); hits overwrite
    # it. Channel by channel: numpy scatters one row far faster than a (3, N) block.
    level = _sky_level(dz)
    for c in range(3):
        np.multiply(level, _SKY_BGR[c], out=out[c])
    water = np.flatnonzero(material == Material.WATER)
    if water.size:
        t = hits.t_m[water]
        wx, wy, wz = np.take(directions_map, water, axis=1)
        px, py = ox + t * wx, oy + t * wy
        # Illumination grows along one map direction (sun from one side, far trees, ...).
        gradient = np.clip(1.0 + gx * px + gy * py, 0.4, 1.8)
        sun_z = np.float32(lighting.sun_irradiance * float(sun[2]))
        if sun_visible is None:
            # Every ray sunlit: the float32 sum sky + sun once, not once per ray.
            sunlit = None
            irradiance = gradient * (np.float32(lighting.sky_irradiance) + sun_z)
        else:
            sunlit = sun_visible[water]
            irradiance = gradient * (lighting.sky_irradiance + sun_z * sunlit)
        body, sky = _water(px, py, wx, wy, wz, stamp_ns, lighting, textures,
                           np.asarray(irradiance, dtype=np.float32), sunlit)
        for c in range(3):
            out[c][water] = _WATER_BGR[c] * body + _SKY_BGR[c] * sky
    if solid.size:
        _shade_solid(hits, solid, (ox, oy, oz), directions_map, lighting, textures, shadows,
                     sun_visible, out)
    return out


def _shade_solid(hits: Hits, solid: npt.NDArray[np.int64] | None,
                 origin: tuple[np.float32, np.float32, np.float32], directions_map: F32Array,
                 lighting: LightingConfig, textures: SurfaceTextures,
                 shadows: ShadowBands, sun_visible: npt.NDArray[np.bool_] | None,
                 out: F32Array) -> F32Array:
    # Walls, deck, dock and tags: the rays `solid` of the batch (None: every ray).
    ox, oy, oz = origin
    sun = lighting.sun_direction_map
    gx = np.float32(lighting.gradient_per_m * math.cos(lighting.gradient_azimuth_rad))
    gy = np.float32(lighting.gradient_per_m * math.sin(lighting.gradient_azimuth_rad))
    if solid is None:
        t, kind, white = hits.t_m, hits.material, hits.white
        sx, sy, sz = directions_map
        normals = hits.normal_map.copy()
    else:
        t, kind, white = hits.t_m[solid], hits.material[solid], hits.white[solid]
        sx, sy, sz = np.take(directions_map, solid, axis=1)
        normals = np.take(hits.normal_map, solid, axis=1)
    points = np.stack([ox + t * sx, oy + t * sy, oz + t * sz])
    # Light both sides of a face alike: turn its normal toward the viewer.
    toward = sx * normals[0] + sy * normals[1] + sz * normals[2]
    normals *= np.where(toward > 0, np.float32(-1.0), np.float32(1.0))[None, :]
    cos_sun = np.maximum(sun[0] * normals[0] + sun[1] * normals[1] + sun[2] * normals[2], 0.0)
    if sun_visible is not None:
        cos_sun *= sun_visible if solid is None else sun_visible[solid]
    gradient = np.clip(1.0 + gx * points[0] + gy * points[1], 0.4, 1.8)
    texture = (lighting.sky_irradiance + lighting.sun_irradiance * cos_sun) * gradient
    if shadows:
        texture *= shadows.factor(points, normals)
    if np.any(kind != Material.TAG):
        # Texture coordinates from the two map axes spanning the face (its normal's
        # dominant axis): walls facing x use (y, z), walls facing y use (x, z), tops
        # (x, y). Tags have no texture (contrast 0): a frame of tag samples skips it.
        a = np.where(np.abs(normals[0]) > 0.7, points[1], points[0])
        b = np.where(np.abs(normals[2]) > 0.7, points[1], points[2])
        b *= _STRETCH[kind]
        grain = _sample(textures, a, b)
        grain *= _CONTRAST[kind]
        grain += np.float32(1.0)
        texture *= grain
    code = _SOLID_CODE[kind] + white
    for c in range(3):
        if solid is None:
            np.multiply(_PALETTE[c].take(code), texture, out=out[c])
        else:
            out[c][solid] = _PALETTE[c].take(code) * texture
    return out


def _water(px: F32Array, py: F32Array, dx: F32Array, dy: F32Array, dz: F32Array,
           stamp_ns: int, lighting: LightingConfig, textures: SurfaceTextures,
           irradiance: F32Array, sunlit: npt.NDArray[np.bool_] | None
           ) -> tuple[F32Array, F32Array]:
    # Returns the water body's and the reflected sky's shares of the radiance (sunlit
    # None: every ray is).
    t_s = (stamp_ns % 3_600_000_000_000) * 1e-9
    # Ripple height h = sum a_i sin(k_i . p - w_i t + phi_i) with a_i k_i = slope scale;
    # the surface normal is (-dh/dx, -dh/dy, 1) normalised.
    slope = lighting.ripple_slope / math.sqrt(0.5 * len(textures.waves))
    hx = hy = None
    for kx, ky, omega, phase in textures.waves.astype(float):
        c = np.cos(np.float32(kx) * px + np.float32(ky) * py
                   + np.float32((phase - omega * t_s) % (2 * math.pi)))
        k = math.hypot(kx, ky)
        # The first wave's term starts the sums (a cosine is never exactly 0, so 0 + x
        # would give the same bits).
        wave_x, wave_y = c * np.float32(slope * kx / k), c * np.float32(slope * ky / k)
        if hx is None or hy is None:
            hx, hy = wave_x, wave_y
        else:
            hx += wave_x
            hy += wave_y
    if hx is None or hy is None:
        hx = hy = np.zeros(px.size, dtype=np.float32)
    nz = 1.0 / np.sqrt(1.0 + hx * hx + hy * hy)
    nx, ny = -hx * nz, -hy * nz
    cos_view = np.clip(-(dx * nx + dy * ny + dz * nz), 0.0, 1.0)
    # Mirror direction r = d + 2 cos n; its height sets the sky brightness, its
    # closeness to the sun the glint.
    twice = 2.0 * cos_view
    rz = dz + twice * nz
    # Schlick: F = F0 + (1 - F0)(1 - cos)^5.
    m = 1.0 - cos_view
    m2 = m * m
    fresnel = _WATER_F0 + (1.0 - _WATER_F0) * (m2 * m2 * m)
    # Low-frequency colour variation (depth, algae) over metres.
    tint = _sample(textures, px * np.float32(0.05), py * np.float32(0.05))
    tint *= np.float32(0.25)
    tint += np.float32(1.0)
    body = tint * irradiance * (1.0 - fresnel)
    sky = _sky_level(rz)
    sky *= np.float32(0.8) * fresnel
    sun = lighting.sun_direction_map
    cos_glint = (dx + twice * nx) * sun[0] + (dy + twice * ny) * sun[1] + rz * sun[2]
    near = np.nonzero(cos_glint > 0.97 if sunlit is None else (cos_glint > 0.97) & sunlit)[0]
    if near.size:
        sky[near] += cos_glint[near] ** 300 * (lighting.sun_glint * fresnel[near])
    return np.asarray(body, dtype=np.float32), sky
