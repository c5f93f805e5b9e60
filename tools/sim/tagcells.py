"""Which cell of which tag a point on a tag falls in: the renderer's tag bitmaps.

`RaycastScene` finds that a ray hits tag i at distance t (open3d, or the tag's plane for
sub-pixel rays known to land on it); `TagCells` turns (origin, direction, t, i) into the
tag-frame point and the white or black cell under it. Per-tag constants are laid out once
as (T,) rows so that every ray's lookup is a few flat gathers and row operations.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from tools.sim.scene import TagQuad

__all__ = ["TagCells"]

F32Array = npt.NDArray[np.float32]
I64Array = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


class TagCells:
    """The tags' poses and bitmaps, for cell lookups of ray hits.

    Args:
        quads: the scene's tags, at least one.
    """

    def __init__(self, quads: tuple[TagQuad, ...]) -> None:
        self._R_map_tag = np.stack([q.T_map_tag[:3, :3] for q in quads]).astype(np.float32)
        self._t_map_tag = np.stack([q.T_map_tag[:3, 3] for q in quads]).astype(np.float32)
        # Tag normals as (3, T) rows, one per map axis.
        self.normal_rows = np.ascontiguousarray(self._R_map_tag[:, :, 2].T)
        side = max(q.white_cells.shape[0] for q in quads)
        bitmaps = np.ones((len(quads), side, side), dtype=bool)
        for i, q in enumerate(quads):
            bitmaps[i, : q.white_cells.shape[0], : q.white_cells.shape[1]] = q.white_cells
        # Flat, so that a cell lookup is one `take` (a 3-index gather costs 3x more).
        self._bitmaps = bitmaps.reshape(-1)
        self._side = side
        cells = np.array([q.white_cells.shape[0] for q in quads], dtype=np.int32)
        cell_m = np.array([q.cell_m for q in quads], dtype=np.float32)
        self._last_cell = cells - 1
        # Per tag, the lookup's float64 constants (half the printed side, the cell),
        # gathered per ray rather than recomputed per ray (the same float64 values).
        self._half_m = 0.5 * cells * cell_m
        self._cell_m = cell_m.astype(np.float64)
        # Tag-frame x and y axes and origins as (T,) rows, for planar gathers.
        self._axes_xy = [[np.ascontiguousarray(self._R_map_tag[:, j, i]) for j in range(3)]
                         for i in range(2)]
        self._origin_rows = [np.ascontiguousarray(self._t_map_tag[:, j]) for j in range(3)]

    def white_of(self, origin: F32Array, ray_dirs: F32Array, t_m: F32Array,
                 ids: I64Array) -> BoolArray:
        """Return (N,) True where the hit o + t d on tag `ids` lands on a white cell.

        Args:
            origin: (3,) the rays' common origin, map, m.
            ray_dirs: (3, N) unit directions, one row per component.
            t_m: (N,) distances to the hits, m.
            ids: (N,) tag index of each hit.
        """
        # p_tag = R_map_tag^T (o + t d - t_map_tag); only x, y matter on the quad. Row by
        # row, summed over j in order as einsum("nji,nj->ni") sums (same float32 bits).
        offset = []
        for j in range(3):
            component = t_m * ray_dirs[j]
            component += origin[j]
            component -= np.take(self._origin_rows[j], ids)
            offset.append(component)
        local = []
        for axis in self._axes_xy:
            total = np.take(axis[0], ids) * offset[0]
            total += np.take(axis[1], ids) * offset[1]
            total += np.take(axis[2], ids) * offset[2]
            local.append(total)
        return self._white_at(ids, local[0], local[1])

    def plane_hits(self, origin: F32Array, directions_map: F32Array, ids: I64Array
                   ) -> tuple[F32Array, F32Array, BoolArray]:
        """Intersect rays with the planes of the tags they are known to hit.

        t = n . (c - o) / (n . d) written in the tag frame, then the cell as `white_of`.

        Args:
            origin: (3,) the rays' common origin, map, m.
            directions_map: (3, N) unit directions.
            ids: (N,) the tag each ray hits.

        Returns:
            (t_m (N,), normals (3, N), white (N,)).
        """
        at_origin, along = self._tag_frame(origin, directions_map, ids)
        t = -at_origin[2] / along[2]
        white = self.white_of(origin, directions_map, t, ids)
        return t, np.take(self.normal_rows, ids, axis=1), white

    def _tag_frame(self, origin_map: F32Array, directions_map: F32Array,
                   ids: I64Array) -> tuple[list[F32Array], list[F32Array]]:
        # For each tag axis a (x, y, normal) and ray: a . (o - t_map_tag) and a . d, so
        # that the ray's point at t has tag-frame coordinate a . (o - c) + t a . d.
        origin = np.asarray(origin_map, dtype=np.float32).reshape(3)
        axes = self._R_map_tag.transpose(0, 2, 1)
        at_origin = np.einsum("tac,tc->ta", axes, origin - self._t_map_tag)
        along = []
        for a in range(3):
            total = np.take(axes[:, a, 0], ids) * directions_map[0]
            total += np.take(axes[:, a, 1], ids) * directions_map[1]
            total += np.take(axes[:, a, 2], ids) * directions_map[2]
            along.append(total)
        return [np.take(at_origin[:, a], ids) for a in range(3)], along

    def _white_at(self, ids: I64Array, x_m: F32Array, y_m: F32Array) -> BoolArray:
        # Cell (row, col) of a tag-frame point: columns run with +x, rows down from +y.
        last = np.take(self._last_cell, ids)
        cell_m = np.take(self._cell_m, ids)
        half = np.take(self._half_m, ids)
        col = np.floor((x_m + half) / cell_m).astype(np.int64)
        row = np.floor((half - y_m) / cell_m).astype(np.int64)
        np.clip(col, 0, last, out=col)
        np.clip(row, 0, last, out=row)
        # Flat index (id, row, col) into the (T, side, side) bitmaps.
        row += ids * self._side
        row *= self._side
        row += col
        return np.asarray(np.take(self._bitmaps, row), dtype=bool)
