"""Soft shadow bands across tags (a post's or a railing's shadow), and the light they leave.

`make_tag_shadows` draws the bands once per seed; `ShadowBands` holds them with a coarse
grid over the map that says which bands can darken which cell, so that the light at a
batch of surface points costs one cell lookup per point, and each band's exact test
runs only on the points of the cells that list it, not on every point of the batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt

from tags.layout import TagLayout
from tags.types import FloatArray

if TYPE_CHECKING:
    from tools.sim.photometric import PhotometricConfig

__all__ = ["ShadowBands", "ShadowStrip", "make_tag_shadows", "shadow_factor"]

F32Array = npt.NDArray[np.float32]
I64Array = npt.NDArray[np.int64]

# Shadow bands are cast by things near their tag (a post, a railing): they reach this far
# from the band's origin within the wall plane, m.
_SHADOW_REACH_M = 0.6
# A band darkens points within this distance of its plane, m.
_PLANE_TOLERANCE_M = 0.02
# Side of the lookup grid's cubic cells, m, and the slack added to every bound (far above
# the float32 rounding of points a few metres from the origin), m.
_CELL_M = 0.05
_SLACK_M = 1e-3


@dataclass(frozen=True)
class ShadowStrip:
    """A soft-edged band of shadow on a planar surface (the shadow of a post or railing).

    Attributes:
        origin_map: a point on the band's centre line, on the surface, m.
        normal_map: the surface's unit normal (the band applies to surfaces facing it).
        across_map: unit vector in the surface, perpendicular to the band.
        half_width_m: half the band's width, m.
        penumbra_m: width of its soft edges, m.
        depth: fraction of light removed in the umbra.
    """

    origin_map: FloatArray
    normal_map: FloatArray
    across_map: FloatArray
    half_width_m: float
    penumbra_m: float
    depth: float

    @cached_property
    def rows(self) -> _StripRows:
        """The float32 vectors and pre-filter bounds `shadow_factor` uses, made once."""
        normal = self.normal_map.astype(np.float32)
        across = self.across_map.astype(np.float32)
        # Cheap pre-filter, a box round the band's reach: along the plane's dominant axis
        # (exact for walls along x or y) a point within 2 cm of the plane and the reach
        # of the origin differs from it by at most `depth`; along the others by `reach`.
        axis = int(np.argmax(np.abs(normal)))
        n_axis = float(abs(normal[axis]))
        reach = _SHADOW_REACH_M + 0.02
        depth = (0.02 + reach * math.sqrt(max(0.0, 1.0 - n_axis**2))) / n_axis
        bound = np.full(3, reach, dtype=np.float32)
        bound[axis] = depth
        origin = self.origin_map.astype(np.float32)
        return _StripRows(normal, origin, across, np.cross(normal, across), axis, depth, reach,
                          origin - bound, origin + bound)


class _StripRows(NamedTuple):
    # A strip's constants in float32 (see `ShadowStrip.rows`).
    normal: F32Array
    origin: F32Array
    across: F32Array
    along: F32Array
    axis: int
    depth_m: float
    reach_m: float
    low: F32Array
    high: F32Array



def make_tag_shadows(
    layout: TagLayout, rng: np.random.Generator, config: PhotometricConfig
) -> tuple[ShadowStrip, ...]:
    """Choose tags that get a shadow edge across them and build the shadow bands.

    Each chosen tag gets a band, tilted up to 35 deg from vertical, whose one edge crosses
    the black square, so part of the tag is lit and part is not.

    Args:
        layout: the tags.
        rng: randomness (deterministic per seed).
        config: shadow fraction, depth and penumbra.
    """
    strips = []
    for spec in sorted(layout, key=lambda s: s.tag_id):
        draw = rng.uniform(size=6)
        if draw[0] >= config.shadow_fraction:
            continue
        R = np.asarray(spec.T_map_tag.rotation().matrix())
        centre = np.asarray(spec.T_map_tag.translation())
        tilt = (draw[1] - 0.5) * math.radians(70.0)
        across = R[:, 0] * math.cos(tilt) + R[:, 1] * math.sin(tilt)
        half_width = 0.05 + 0.25 * float(draw[2])
        # Put one band edge within the middle 60 % of the black square.
        edge = (draw[3] - 0.5) * 0.6 * spec.size_m
        side = 1.0 if draw[4] < 0.5 else -1.0
        origin = centre + across * (edge + side * half_width)
        lo, hi = config.shadow_penumbra_m
        depth_lo, depth_hi = config.shadow_depth
        strips.append(ShadowStrip(origin, R[:, 2].copy(), across, half_width,
                                  lo + (hi - lo) * float(draw[5]),
                                  depth_lo + (depth_hi - depth_lo) * float(rng.uniform())))
    return tuple(strips)


def _word_for(bands: int) -> type[np.unsignedinteger[Any]]:
    # The narrowest unsigned integer with a bit per band (up to 64).
    for word in (np.uint8, np.uint16, np.uint32):
        if bands <= np.iinfo(word).bits:
            return word
    return np.uint64


class ShadowBands:
    """The shadow bands of a scene, with the grid that finds the points each can darken.

    A cell of the grid lists a band when the cell's centre passes the band's tests
    (within 2 cm of its plane, its reach along it, its half width and half penumbra
    across it, beyond which the coverage is 0, and its pre-filter box) loosened by the
    cell's half diagonal: a point of a cell the band does not list is one the band
    multiplies by exactly 1, so leaving it out changes no bit.

    Args:
        strips: the bands, in the order their factors multiply.
    """

    def __init__(self, strips: tuple[ShadowStrip, ...]) -> None:
        self.strips = strips
        self._shape = (1, 1, 1)
        self._lower_m = np.zeros(3)
        # Per group of up to 64 bands: each cell's bands as the bits of one word.
        self._words: list[npt.NDArray[np.unsignedinteger[Any]]] = []
        self._low = np.array([strip.rows.low for strip in strips]).reshape(-1, 3)
        self._high = np.array([strip.rows.high for strip in strips]).reshape(-1, 3)
        if not strips:
            return
        extents = [self._extent(strip) for strip in strips]
        origins = np.array([strip.rows.origin for strip in strips], dtype=float)
        # Three spare cells on every side: the rim, where points outside the grid are
        # clipped to, is farther from every band than a cell's half diagonal.
        self._lower_m = np.min(origins - extents, axis=0) - 3.0 * _CELL_M
        upper = np.max(origins + extents, axis=0) + 3.0 * _CELL_M
        shape = np.ceil((upper - self._lower_m) / _CELL_M).astype(int)
        self._shape = (int(shape[0]), int(shape[1]), int(shape[2]))
        half_diagonal = 0.5 * math.sqrt(3.0) * _CELL_M + _SLACK_M
        # The narrowest word that holds a group's bits: the per-band tests read it once per
        # point near a band.
        self._words = [np.zeros(self._shape, dtype=_word_for(min(64, len(strips) - start)))
                       for start in range(0, len(strips), 64)]
        for index, (strip, extent) in enumerate(zip(strips, extents)):
            c = strip.rows
            # The cells of the band's box (and one more each way), centres as offsets.
            first = np.maximum(np.floor((origins[index] - extent - self._lower_m) / _CELL_M)
                               .astype(int) - 1, 0)
            last = np.minimum(np.ceil((origins[index] + extent - self._lower_m) / _CELL_M)
                              .astype(int) + 1, shape)
            axes = [self._lower_m[k] + _CELL_M * (np.arange(first[k], last[k]) + 0.5)
                    - origins[index][k] for k in range(3)]
            offset = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
            listed = np.all(np.abs(offset) < extent + 0.5 * _CELL_M + _SLACK_M, axis=-1)
            for axis, bound in ((c.normal, _PLANE_TOLERANCE_M), (c.along, _SHADOW_REACH_M),
                                (c.across, strip.half_width_m + 0.5 * strip.penumbra_m)):
                listed &= np.abs(offset @ axis.astype(float)) < bound + half_diagonal
            block = self._words[index // 64][first[0]: last[0], first[1]: last[1],
                                             first[2]: last[2]]
            block[listed] |= block.dtype.type(1 << (index % 64))
        self._words = [word.reshape(-1) for word in self._words]

    def __bool__(self) -> bool:
        return bool(self.strips)

    @staticmethod
    def _extent(strip: ShadowStrip) -> FloatArray:
        # Half extents of the box round what the band can darken, per map axis: its
        # rectangle in the plane (reach along, half width and penumbra across, 2 cm
        # off), within its pre-filter bounds.
        c = strip.rows
        box = (_PLANE_TOLERANCE_M * np.abs(c.normal) + _SHADOW_REACH_M * np.abs(c.along)
               + (strip.half_width_m + 0.5 * strip.penumbra_m) * np.abs(c.across))
        bound = np.full(3, c.reach_m)
        bound[c.axis] = c.depth_m
        return np.asarray(np.minimum(box.astype(float), bound) + _SLACK_M)

    def _cell_of(self, points_map: F32Array) -> I64Array:
        # Flat grid cell of each point, clipped onto the grid's rim outside it.
        flat: I64Array | None = None
        for axis in range(3):
            scaled = points_map[axis] - np.float32(self._lower_m[axis])
            scaled *= np.float32(1.0 / _CELL_M)
            np.clip(scaled, 0.0, self._shape[axis] - 1, out=scaled)
            index = scaled.astype(np.int64)
            if flat is None:
                flat = index
            else:
                flat *= self._shape[axis]
                flat += index
        assert flat is not None
        return flat

    def factor(self, points_map: F32Array, normals_map: F32Array) -> F32Array:
        """Return the fraction of light reaching each point (1 = unshadowed).

        A band darkens points within 2 cm of its surface plane (and 0.6 m of its origin)
        whose normal faces the same way; its edges ramp linearly over the penumbra.

        Args:
            points_map: (3, N) surface points, one row per component, m.
            normals_map: (3, N) unit surface normals, one row per component.
        """
        light = np.ones(points_map.shape[1], dtype=np.float32)
        if points_map.shape[1] == 0 or not self.strips:
            return light
        cell = self._cell_of(points_map)
        # The points' bounding box: a band whose reach misses it is skipped (the box of
        # every point of the batch, as before the grid, so the same bands are).
        low, high = points_map.min(axis=1), points_map.max(axis=1)
        missed = np.any((self._high < low) | (self._low > high), axis=1)
        for group, word in enumerate(self._words):
            bits = word.take(cell)
            near = np.flatnonzero(bits)
            if near.size == 0:
                continue
            bits = bits[near]
            present = int(np.bitwise_or.reduce(bits))
            for index in range(64 * group, min(64 * group + 64, len(self.strips))):
                bit = 1 << (index % 64)
                if missed[index] or not present & bit:
                    continue
                rows = near[(bits & bits.dtype.type(bit)) != 0]
                self._darken(light, self.strips[index], rows, points_map, normals_map)
        return light

    @staticmethod
    def _darken(light: F32Array, strip: ShadowStrip, rows: I64Array, points_map: F32Array,
                normals_map: F32Array) -> None:
        # The band's exact test and factor on the points `rows` of its cells, in place.
        c = strip.rows
        offset = np.empty((3, rows.size), dtype=np.float32)
        normals = np.empty((3, rows.size), dtype=np.float32)
        for axis in range(3):
            # mode="clip": the rows are in range, and `out` with the default mode goes
            # through a buffer.
            np.take(points_map[axis], rows, out=offset[axis], mode="clip")
            offset[axis] -= c.origin[axis]
            np.take(normals_map[axis], rows, out=normals[axis], mode="clip")
        # The pre-filter box, then within 2 cm of the plane, facing the same way, within
        # the reach along the band.
        keep = np.abs(offset[c.axis]) < c.depth_m
        for other in (a for a in range(3) if a != c.axis):
            keep &= np.abs(offset[other]) < c.reach_m
        keep &= np.abs(c.normal @ offset) < _PLANE_TOLERANCE_M
        keep &= c.normal @ normals > 0.9
        keep &= np.abs(c.along @ offset) < _SHADOW_REACH_M
        across = np.abs(c.across @ offset)
        # Coverage 1 inside, 0 outside, linear across a penumbra centred on the edge.
        coverage = np.clip((strip.half_width_m - across) / strip.penumbra_m + 0.5, 0.0, 1.0)
        pick = np.flatnonzero(keep)
        light[rows[pick]] *= (1.0 - strip.depth * coverage[pick]).astype(np.float32)


def shadow_factor(points_map: F32Array, normals_map: F32Array,
                  shadows: tuple[ShadowStrip, ...]) -> F32Array:
    """Return the fraction of light reaching each point (1 = unshadowed).

    As `ShadowBands.factor`, building the bands' grid for this one call.

    Args:
        points_map: (3, N) surface points, one row per component, m.
        normals_map: (3, N) unit surface normals, one row per component.
        shadows: the bands.
    """
    return ShadowBands(shadows).factor(points_map, normals_map)
