"""The open-water shortcut: rays that provably see water, sky or a wall skip the ray caster.

The pool is a box with only the dock in it, so from a camera inside it most rays are
settled by a few plane distances and one slab test per box round the dock; open3d then
only casts what is left (the dock, rays near tags, a camera outside the box).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from tags.types import FloatArray

__all__ = ["OpenWater"]

F32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class OpenWater:
    """What lets most rays skip the ray caster: the pool is a box with only the dock in it.

    From a camera inside the walls and below their top, a ray that reaches the water
    plane (going down) or the walls' top plane (going up) inside the pool, and whose path
    there misses the dock, sees water or sky: nothing else is in the box. Tags are
    covered because each lies within the scene's mounting tolerance of a wall or a dock face (the
    pool is shrunk and the dock grown by more than that); `build_scene` leaves this out
    when some tag is elsewhere. Likewise a ray that leaves the box through a wall, and
    misses the dock on the way, hits that wall (tags on it are cast for separately).

    Attributes:
        x_range_m, y_range_m: the pool shrunk by a margin, m.
        wall_height_m: height of the walls' top, m.
        dock_boxes_m: (B, 2, 3) boxes round the dock, (min corner, max corner), m.
        walls_m: the walls themselves, (x_min, x_max, y_min, y_max), m.
    """

    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]
    wall_height_m: float
    dock_boxes_m: FloatArray
    walls_m: tuple[float, float, float, float]

    def resolve(self, origin_map: npt.NDArray[np.floating[Any]], directions_map: F32Array
                ) -> tuple[BoolArray, BoolArray, F32Array] | None:
        """Find the rays that provably hit the water or nothing.

        Args:
            origin_map: (3,) ray origin, m.
            directions_map: (3, N) unit directions.

        Returns:
            (water, sky, t_water_m): masks of rays that see water / sky and the distance
            to the water; None when the origin is outside the box (no shortcut then).
        """
        ox, oy, oz = (float(v) for v in origin_map)
        (x0, x1), (y0, y1), h = self.x_range_m, self.y_range_m, self.wall_height_m
        if not (x0 < ox < x1 and y0 < oy < y1 and 0.0 < oz < h):
            return None
        dx, dy, dz = directions_map
        down = dz < -1e-6
        up = dz > 1e-6
        # Distance to the plane the ray leaves the box through: water (z = 0) or top.
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_z = np.float32(1.0) / dz
        # The plane's offset picked per ray, then one product (the same per-ray product
        # as picking between two products, at a third of the passes).
        t = np.where(down, np.float32(-oz), np.float32(h - oz))
        t *= inv_z
        px, py = ox + t * dx, oy + t * dy
        clear = (down | up) & (px > x0) & (px < x1) & (py > y0) & (py < y1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = (np.float32(1.0) / dx, np.float32(1.0) / dy, inv_z)
        clear &= self._misses_dock((ox, oy, oz), inv, t)
        return clear & down, clear & up, t

    def wall_hits(self, origin_map: npt.NDArray[np.floating[Any]], directions_map: F32Array
                  ) -> tuple[BoolArray, F32Array, F32Array]:
        """Find the rays (from an origin `resolve` accepts) that provably hit a wall.

        Args:
            origin_map: (3,) ray origin inside the box, m.
            directions_map: (3, N) unit directions.

        Returns:
            (hit, t_m, normal_map): the mask, and for every ray the distance to and the
            inward (3, N) normal of the wall it would leave the pool through.
        """
        ox, oy, oz = (float(v) for v in origin_map)
        x_min, x_max, y_min, y_max = self.walls_m
        dx, dy, dz = directions_map
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = (np.float32(1.0) / dx, np.float32(1.0) / dy, np.float32(1.0) / dz)
        # Distance to each pair's plane ahead (inf along it): |plane - o| / |d|.
        t_x = np.where(dx > 0, np.float32(x_max - ox), np.float32(ox - x_min)) * np.abs(inv[0])
        t_y = np.where(dy > 0, np.float32(y_max - oy), np.float32(oy - y_min)) * np.abs(inv[1])
        t_z = np.where(dz > 0, np.float32(self.wall_height_m - oz), np.float32(oz))
        t_z *= np.abs(inv[2])
        x_wall = t_x <= t_y
        t = np.minimum(t_x, t_y)
        hit = (t < t_z) & self._misses_dock((ox, oy, oz), inv, t)
        normal = np.zeros((3, dx.size), dtype=np.float32)
        normal[0] = np.where(x_wall, -np.sign(dx), np.float32(0.0))
        normal[1] = np.where(x_wall, np.float32(0.0), -np.sign(dy))
        return hit, t, normal

    def _misses_dock(self, origin: tuple[float, float, float],
                     inv: tuple[F32Array, F32Array, F32Array], t: F32Array) -> BoolArray:
        # Slab test per box: the segment [0, t] enters every slab before it leaves any.
        clear: BoolArray | None = None
        a, b, near, far = (np.empty_like(t) for _ in range(4))
        for lo, hi in self.dock_boxes_m:
            for axis, o in enumerate(origin):
                np.multiply(np.float32(lo[axis] - o), inv[axis], out=a)
                np.multiply(np.float32(hi[axis] - o), inv[axis], out=b)
                if axis == 0:
                    # The segment starts at 0 and ends at t: the first slab clips that.
                    np.maximum(np.float32(0.0), np.minimum(a, b), out=near)
                    np.minimum(t, np.maximum(a, b), out=far)
                else:
                    np.maximum(near, np.minimum(a, b), out=near)
                    np.minimum(far, np.maximum(a, b), out=far)
            misses = ~(near <= far)
            clear = misses if clear is None else clear & misses
        return np.ones(t.shape, dtype=bool) if clear is None else clear
