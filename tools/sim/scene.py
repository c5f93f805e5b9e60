"""The pool as a triangle mesh, and ray casting against it with open3d.

`build_scene` turns a `WorldConfig` into plain arrays (surfaces with a material each, and
the tags as textured quads at their surveyed pose); `RaycastScene` loads them into two
`open3d.t.geometry.RaycastingScene`s and answers "what does this ray hit first".

Tags live in a scene of their own: a tag is drawn exactly at `T_map_tag` (which is the
truth every test compares against) and wins over the wall behind it whenever the two hits
are within a mounting tolerance along the ray, so a layout that puts a tag flush with its
wall renders without z-fighting instead of needing a fudge offset.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
import numpy.typing as npt
import open3d as o3d

from planning.world import WorldConfig
from tags.family import family_size_cells, official_tag_image
from tags.types import FloatArray
from tools.errors import ToolError
from tools.sim.openwater import OpenWater
from tools.sim.tagcells import TagCells

__all__ = ["Hits", "Material", "OpenWater", "RaycastScene", "SceneMesh", "Surface", "TagQuad",
           "build_scene"]

F32Array = npt.NDArray[np.float32]
I32Array = npt.NDArray[np.int32]
U8Array = npt.NDArray[np.uint8]
BoolArray = npt.NDArray[np.bool_]

# How far behind a tag (along its normal) another surface may lie and still count as
# the surface the tag is stuck to, m. Printed tags sit 0-2 mm proud of their wall.
_MOUNT_TOLERANCE_M = 3e-3
# Below-water parts of walls and dock are never seen (the water is opaque) but extend a
# little so no crack opens at the waterline when the camera bobs.
_BELOW_WATER_M = 0.05
# The deck around the pool, beyond the coping, m: far enough to fill the view above walls.
_DECK_EXTENT_M = 6.0


class Material(IntEnum):
    """What a ray hit; `NONE` is a miss (sky)."""

    NONE = 0
    WATER = 1
    WALL = 2
    DECK = 3
    DOCK = 4
    TAG = 5


@dataclass(frozen=True)
class Surface:
    """A triangle mesh of one material, map frame.

    Attributes:
        name: for debugging and tests ("wall x=-0.5", "dock +y", ...).
        material: what it is made of.
        vertices_map: (V, 3) float32 vertices, m.
        triangles: (T, 3) uint32 vertex indices.
    """

    name: str
    material: Material
    vertices_map: F32Array
    triangles: npt.NDArray[np.uint32]


@dataclass(frozen=True)
class TagQuad:
    """One tag as drawn: its pose, bitmap and extent.

    Attributes:
        tag_id: family id.
        T_map_tag: 4x4 pose of the tag frame in map.
        size_m: side of the black square, m.
        white_cells: (C, C) bool, True = white; row 0 is the tag's top (+y), column 0 its
            left (-x), quiet zone included.
        cell_m: side of one cell, m.
    """

    tag_id: int
    T_map_tag: FloatArray
    size_m: float
    white_cells: npt.NDArray[np.bool_]
    cell_m: float

    @property
    def half_extent_m(self) -> float:
        """Half the side of the printed square including its quiet zone, m."""
        return float(0.5 * self.cell_m * self.white_cells.shape[0])


@dataclass(frozen=True)
class SceneMesh:
    """The static world: surfaces (environment), tag quads, and the open-water shortcut."""

    surfaces: tuple[Surface, ...]
    tags: tuple[TagQuad, ...]
    open_water: OpenWater | None = None


def _quad(corners: FloatArray) -> tuple[F32Array, npt.NDArray[np.uint32]]:
    # Two triangles, counter-clockwise seen from the side the normal points to.
    vertices = np.asarray(corners, dtype=np.float32).reshape(4, 3)
    return vertices, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)


def _merge(quads: list[FloatArray]) -> tuple[F32Array, npt.NDArray[np.uint32]]:
    vertices, triangles = [], []
    for i, corners in enumerate(quads):
        v, t = _quad(corners)
        vertices.append(v)
        triangles.append(t + 4 * i)
    return np.concatenate(vertices), np.concatenate(triangles).astype(np.uint32)


def _box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> list[FloatArray]:
    c = np.array([[x, y, z] for z in (z0, z1) for y in (y0, y1) for x in (x0, x1)])
    # Corner index = 4 iz + 2 iy + ix; each face counter-clockwise seen from outside.
    faces = [(0, 2, 6, 4), (1, 5, 7, 3), (0, 4, 5, 1), (2, 3, 7, 6), (0, 1, 3, 2), (4, 6, 7, 5)]
    return [c[list(f)] for f in faces]


def _surface(name: str, material: Material, quads: list[FloatArray]) -> Surface:
    vertices, triangles = _merge(quads)
    return Surface(name, material, vertices, triangles)


def build_scene(world: WorldConfig, quiet_zone_cells: int = 1) -> SceneMesh:
    """Build the pool's mesh: water, walls, deck, the dock's two blocks and the tags.

    The dock is a block against the x = back_x wall spanning |y| < face_half_width and
    reaching to x = back_x + finger_length, with the berth slot |y| < half_width cut out;
    its top is `height_m` above the waterline.

    Args:
        world: the world (pool, dock, tag layout).
        quiet_zone_cells: white margin printed around each tag's black square, cells.

    Returns:
        The mesh; tags in layout order sorted by id.

    Raises:
        ToolError: if the dock does not fit the pool or the tag family has no bitmaps.
    """
    p, d = world.pool, world.dock
    zb, h = -_BELOW_WATER_M, p.wall_height_m
    if not (p.x_min_m <= d.back_x_m < d.back_x_m + d.finger_length_m < p.x_max_m
            and d.half_width_m < d.face_half_width_m < p.y_max_m
            and -d.face_half_width_m > p.y_min_m):
        raise ToolError("the dock does not fit inside the pool walls")
    x0, x1, y0, y1 = p.x_min_m, p.x_max_m, p.y_min_m, p.y_max_m
    water = [np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])]
    # Inner wall faces, normals pointing into the pool.
    walls = [
        np.array([[x0, y1, zb], [x0, y0, zb], [x0, y0, h], [x0, y1, h]]),
        np.array([[x1, y0, zb], [x1, y1, zb], [x1, y1, h], [x1, y0, h]]),
        np.array([[x0, y0, zb], [x1, y0, zb], [x1, y0, h], [x0, y0, h]]),
        np.array([[x1, y1, zb], [x0, y1, zb], [x0, y1, h], [x1, y1, h]]),
    ]
    e = _DECK_EXTENT_M
    deck = [
        np.array([[x0 - e, y0 - e, h], [x0, y0 - e, h], [x0, y1 + e, h], [x0 - e, y1 + e, h]]),
        np.array([[x1, y0 - e, h], [x1 + e, y0 - e, h], [x1 + e, y1 + e, h], [x1, y1 + e, h]]),
        np.array([[x0, y0 - e, h], [x1, y0 - e, h], [x1, y0, h], [x0, y0, h]]),
        np.array([[x0, y1, h], [x1, y1, h], [x1, y1 + e, h], [x0, y1 + e, h]]),
    ]
    front = d.back_x_m + d.finger_length_m
    dock = _box(d.back_x_m, front, d.half_width_m, d.face_half_width_m, zb, d.height_m)
    dock += _box(d.back_x_m, front, -d.face_half_width_m, -d.half_width_m, zb, d.height_m)
    surfaces = (
        _surface("water", Material.WATER, water),
        _surface("walls", Material.WALL, walls),
        _surface("deck", Material.DECK, deck),
        _surface("dock", Material.DOCK, dock),
    )
    tags = _tag_quads(world, quiet_zone_cells)
    return SceneMesh(surfaces, tags, _open_water(world, tags))


def _open_water(world: WorldConfig, tags: tuple[TagQuad, ...]) -> OpenWater | None:
    p, d = world.pool, world.dock
    margin = 2.0 * _MOUNT_TOLERANCE_M
    front = d.back_x_m + d.finger_length_m
    # One box round the whole dock (slot included): half the slab tests of two blocks,
    # and the few rays into the slot just go to the ray caster.
    boxes = np.array([
        [[d.back_x_m - margin, -d.face_half_width_m - margin, -_BELOW_WATER_M],
         [front + margin, d.face_half_width_m + margin, d.height_m + margin]],
    ])
    shortcut = OpenWater((p.x_min_m + margin, p.x_max_m - margin),
                         (p.y_min_m + margin, p.y_max_m - margin), p.wall_height_m, boxes,
                         (p.x_min_m, p.x_max_m, p.y_min_m, p.y_max_m))
    for quad in tags:
        h = quad.half_extent_m
        corners = np.array([[sx * h, sy * h, 0.0, 1.0] for sx in (-1, 1) for sy in (-1, 1)])
        points = (corners @ quad.T_map_tag.T)[:, :3]
        near_wall = (np.all(points[:, 0] <= p.x_min_m + margin)
                     or np.all(points[:, 0] >= p.x_max_m - margin)
                     or np.all(points[:, 1] <= p.y_min_m + margin)
                     or np.all(points[:, 1] >= p.y_max_m - margin))
        in_dock = any(np.all((points >= lo) & (points <= hi)) for lo, hi in boxes)
        if not (near_wall or in_dock) or np.any(points[:, 2] >= p.wall_height_m):
            return None
    return shortcut


def _tag_quads(world: WorldConfig, quiet_zone_cells: int) -> tuple[TagQuad, ...]:
    family = world.tags.family
    try:
        black_cells = family_size_cells(family)
    except Exception as exc:  # the family module raises its own errors for unknown names
        raise ToolError(f"cannot draw tag family {family!r}: {exc}") from exc
    quads = []
    for spec in sorted(world.tags, key=lambda s: s.tag_id):
        image = official_tag_image(spec.tag_id, family=family, quiet_zone_cells=quiet_zone_cells)
        quads.append(TagQuad(
            tag_id=spec.tag_id,
            T_map_tag=np.asarray(spec.T_map_tag.matrix(), dtype=float),
            size_m=float(spec.size_m),
            white_cells=np.asarray(image) > 127,
            cell_m=float(spec.size_m) / black_cells,
        ))
    return tuple(quads)


@dataclass(frozen=True)
class Hits:
    """What a batch of rays hit.

    Attributes:
        t_m: (N,) distance along the (unit) ray, m; inf on a miss.
        material: (N,) uint8 `Material`.
        normal_map: (3, N) unit surface normal in map, one row per component (either
            side: shading flips it toward the viewer).
        tag_index: (N,) index into `SceneMesh.tags`, -1 where no tag was hit.
        white: (N,) True where a tag hit lands on a white cell.
    """

    t_m: F32Array
    material: U8Array
    normal_map: F32Array
    tag_index: I32Array
    white: BoolArray


def _tensor(array: Any) -> Any:
    # Zero-copy hand-over to open3d (whose stubs type the constructor too narrowly).
    return o3d.core.Tensor.from_numpy(np.ascontiguousarray(array))


def _rays(origin: F32Array, directions: F32Array, rows: npt.NDArray[np.int64]) -> Any:
    # open3d's (M, 6) ray layout: origin then direction, for the selected rays.
    rays = np.empty((rows.size, 6), dtype=np.float32)
    for axis in range(3):
        # Column by column: a gather per component beats transposing a (3, M) gather.
        rays[:, axis] = origin[axis]
        rays[:, 3 + axis] = directions[axis][rows]
    return _tensor(rays)


class RaycastScene:
    """The mesh loaded into open3d; casts batches of rays.

    Args:
        mesh: the static world.
        nthreads: threads open3d may use (0: one per CPU; open3d's own default
            oversubscribes a 2-core machine and runs 3x slower).
    """

    def __init__(self, mesh: SceneMesh, nthreads: int = 0) -> None:
        self.mesh = mesh
        self._nthreads = nthreads or (os.cpu_count() or 1)
        self._env = o3d.t.geometry.RaycastingScene()
        materials = [Material.NONE]
        for surface in mesh.surfaces:
            self._env.add_triangles(_tensor(surface.vertices_map), _tensor(surface.triangles))
            materials.append(surface.material)
        # geometry id g -> material at index g + 1; open3d's invalid id maps to index 0.
        self._material_of = np.array(materials, dtype=np.uint8)
        self._tags = o3d.t.geometry.RaycastingScene()
        for quad in mesh.tags:
            h = quad.half_extent_m
            local = np.array([[-h, -h, 0.0, 1.0], [h, -h, 0.0, 1.0], [h, h, 0.0, 1.0],
                              [-h, h, 0.0, 1.0]])
            vertices, triangles = _quad((local @ quad.T_map_tag.T)[:, :3])
            self._tags.add_triangles(_tensor(vertices), _tensor(triangles))
        # Which cell of which tag a point falls in (None without tags).
        self._cells = TagCells(mesh.tags) if mesh.tags else None
        # open3d builds its acceleration structure on the first cast; do it here so that
        # threads casting at once never race to build it.
        probe = _tensor(np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 1.0]], dtype=np.float32))
        self._env.cast_rays(probe, nthreads=1)
        self._tags.cast_rays(probe, nthreads=1)

    def cast(self, origin_map: F32Array, directions_map: F32Array,
             tag_candidates: npt.NDArray[np.int64] | None = None) -> Hits:
        """Cast rays from one origin and return what each hits first.

        Args:
            origin_map: (3,) the common ray origin (a camera centre) in map, m.
            directions_map: (3, N) unit ray directions in map, one row per component
                (planar layout: the renderer's per-pixel maths runs on contiguous rows).
            tag_candidates: indices of the rays that may hit a tag (the others are not
                cast against the tags); None casts all.

        Returns:
            The hits, one per ray.

        Raises:
            ToolError: on a malformed origin or directions array.
        """
        origin = np.asarray(origin_map, dtype=np.float32).reshape(-1)
        directions = np.asarray(directions_map, dtype=np.float32)
        if origin.shape != (3,) or directions.ndim != 2 or directions.shape[0] != 3:
            raise ToolError(f"need a (3,) origin and (3, N) directions, got {origin.shape} "
                            f"and {directions.shape}")
        n = directions.shape[1]
        # Normals default to up (the water's); the ray caster and tags overwrite theirs.
        normal = np.zeros((3, n), dtype=np.float32)
        normal[2] = 1.0
        open_water = self.mesh.open_water
        shortcut = open_water.resolve(origin, directions) if open_water is not None else None
        if open_water is None or shortcut is None:
            rest = np.arange(n)
            t_env = np.full(n, np.inf, dtype=np.float32)
            material = np.zeros(n, dtype=np.uint8)
        else:
            water, sky, t_water = shortcut
            t_env = t_water.copy()
            t_env[~water] = np.inf
            # NONE is 0: the mask's bytes times WATER are the materials (no select).
            material = water.astype(np.uint8)
            material *= np.uint8(Material.WATER)
            rest = np.flatnonzero(~(water | sky))
            if tag_candidates is None:
                tag_candidates = rest
            else:
                # Rays resolved as open water or sky cannot reach a tag.
                unresolved = np.zeros(n, dtype=bool)
                unresolved[rest] = True
                tag_candidates = tag_candidates[unresolved[tag_candidates]]
            wall, t_wall, normal_wall = open_water.wall_hits(origin,
                                                              np.take(directions, rest, axis=1))
            rows = rest[wall]
            t_env[rows] = t_wall[wall]
            material[rows] = Material.WALL
            for component, values in zip(normal, normal_wall):
                component[rows] = values[wall]
            rest = rest[~wall]
        if rest.size:
            env = self._env.cast_rays(_rays(origin, directions, rest), nthreads=self._nthreads)
            t_env[rest] = env["t_hit"].numpy()
            # open3d marks a miss with the invalid id (2^32 - 1); +1 wraps it to index 0.
            material[rest] = self._material_of[env["geometry_ids"].numpy() + np.uint32(1)]
            normals = env["primitive_normals"].numpy()
            for axis, component in enumerate(normal):
                component[rest] = normals[:, axis]
        tag_index = np.full(n, -1, dtype=np.int32)
        white = np.zeros(n, dtype=bool)
        if self.mesh.tags:
            candidates = np.arange(n) if tag_candidates is None else tag_candidates
            self._cast_tags(origin, directions, candidates, t_env, material, normal, tag_index,
                            white)
        return Hits(t_env, material, normal, tag_index, white)

    def occluded(self, origins_map: F32Array, directions_map: F32Array) -> BoolArray:
        """Return (N,) True where a ray from the origin hits any environment surface.

        Tags are left out: paper 1 mm proud casts no shadow worth a ray.
        """
        directions = np.ascontiguousarray(directions_map, dtype=np.float32).reshape(-1, 3)
        rays = np.empty((directions.shape[0], 6), dtype=np.float32)
        rays[:, :3] = origins_map
        rays[:, 3:] = directions
        result = self._env.test_occlusions(_tensor(rays), nthreads=self._nthreads)
        return np.asarray(result.numpy(), dtype=bool)

    def _cast_tags(self, origin: F32Array, directions: F32Array,
                   candidates: npt.NDArray[np.int64], t_env: F32Array, material: U8Array,
                   normal: F32Array, tag_index: I32Array, white: BoolArray) -> None:
        cells = self._cells
        if candidates.size == 0 or cells is None:
            return
        tag = self._tags.cast_rays(_rays(origin, directions, candidates),
                                   nthreads=self._nthreads)
        t_tag = tag["t_hit"].numpy()
        hit = np.nonzero(np.isfinite(t_tag))[0]
        if hit.size == 0:
            return
        rows = candidates[hit]
        ids = tag["geometry_ids"].numpy()[hit].astype(np.int64)
        t_tag = t_tag[hit]
        ray_dirs = np.take(directions, rows, axis=1)
        normal_tag = [np.take(values, ids) for values in cells.normal_rows]
        # The along-ray gap between a tag and its wall grows as 1/cos(incidence).
        cos_in = normal_tag[0] * ray_dirs[0] + normal_tag[1] * ray_dirs[1]
        cos_in += normal_tag[2] * ray_dirs[2]
        np.abs(cos_in, out=cos_in)
        wins = t_tag <= t_env[rows] + _MOUNT_TOLERANCE_M / np.maximum(cos_in, 0.05)
        keep = np.flatnonzero(wins)
        rows, ids, t_tag = rows[keep], ids[keep], t_tag[keep]
        t_env[rows] = t_tag
        material[rows] = Material.TAG
        for component, values in zip(normal, normal_tag):
            component[rows] = values[keep]
        tag_index[rows] = ids
        white[rows] = cells.white_of(origin, np.take(ray_dirs, keep, axis=1), t_tag, ids)

    def cast_onto_tags(self, origin_map: F32Array, directions_map: F32Array,
                       tag_index: npt.NDArray[np.integer[Any]]) -> Hits:
        """Intersect rays with the planes of tags they are known to hit.

        For sub-pixel rays of a pixel whose neighbours all see one tag: no ray caster,
        just the plane, t = n . (c - o) / (n . d), and the cell the point falls in (found
        as `cast` finds it, so that a sample on a cell edge falls the same way).

        Args:
            origin_map: (3,) the common ray origin, m.
            directions_map: (3, N) unit directions.
            tag_index: (N,) index into `SceneMesh.tags` of the tag each ray hits.
        """
        origin = np.asarray(origin_map, dtype=np.float32).reshape(3)
        n = directions_map.shape[1]
        ids = np.asarray(tag_index, dtype=np.int64)
        if self._cells is None:
            raise ToolError("the scene has no tags to cast onto")
        t, normal, white = self._cells.plane_hits(origin, directions_map, ids)
        return Hits(t, np.full(n, Material.TAG, dtype=np.uint8), normal, ids.astype(np.int32),
                    white)
