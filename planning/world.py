"""The world from world.yaml: pool walls, the dock, virtual obstacles and the tag layout."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tags.layout import TagLayout, layout_from_fields, layout_to_yaml
from tags.yamlio import Fields, dump_yaml, load_yaml

__all__ = ["Dock", "GeoOrigin", "Pool", "SemicircleObstacle", "WorldConfig",
           "default_dataset_dir", "load_world", "save_world", "world_to_yaml"]


@dataclass(frozen=True)
class Pool:
    """Axis-aligned pool walls in map, m; `wall_height_m` above the waterline."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    wall_height_m: float
    inflation_m: float

    def contains(self, x_m: float, y_m: float, margin_m: float = 0.0) -> bool:
        """Return True if (x, y) is inside the walls by at least `margin_m`."""
        return (self.x_min_m + margin_m <= x_m <= self.x_max_m - margin_m
                and self.y_min_m + margin_m <= y_m <= self.y_max_m - margin_m)


@dataclass(frozen=True)
class Dock:
    """A U-shaped berth: mouth at x = 0, back wall at `back_x_m`, fingers at +-half width.

    Attributes:
        back_x_m: x of the berth's back wall (negative: the dock extends to -x), m.
        half_width_m: inner half width of the berth, m.
        finger_length_m: how far the fingers reach out from the back wall, m.
        finger_thickness_m: thickness of each finger, m.
        height_m: height of the dock above the waterline, m.
        face_half_width_m: half width of the dock's face (the wall either side of the
            mouth on which tags sit), m.
    """

    back_x_m: float
    half_width_m: float
    finger_length_m: float
    finger_thickness_m: float
    height_m: float
    face_half_width_m: float


@dataclass(frozen=True)
class SemicircleObstacle:
    """A virtual obstacle of the potential field: half disc on the pool side (x > x_c)."""

    centre_x_m: float
    centre_y_m: float
    radius_m: float


@dataclass(frozen=True)
class GeoOrigin:
    """WGS-84 position of the map origin, and the map's +x direction (deg from north)."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    map_x_bearing_deg: float


@dataclass(frozen=True)
class WorldConfig:
    """Everything in world.yaml."""

    pool: Pool
    dock: Dock
    obstacles: tuple[SemicircleObstacle, ...]
    origin: GeoOrigin
    tags: TagLayout


def load_world(path: str | Path) -> WorldConfig:
    """Load world.yaml.

    Raises:
        ConfigError: naming the file and field.
    """
    fields = Fields(load_yaml(path), path)
    pool = fields.sub("pool")
    x_min, x_max = (float(v) for v in pool.vector("x_range", 2))
    y_min, y_max = (float(v) for v in pool.vector("y_range", 2))
    if not (x_min < 0 < x_max and y_min < 0 < y_max):
        raise pool.error("x_range", "the pool must contain the map origin (the dock mouth), "
                         f"got x_range [{x_min:g}, {x_max:g}], y_range [{y_min:g}, {y_max:g}]")
    dock = fields.sub("dock")
    obstacles = []
    listed = fields.raw("virtual_obstacles", [])
    if not isinstance(listed, list):
        raise fields.error("virtual_obstacles", f"expected a list of {{centre, radius}}, got "
                           f"{str(listed)[:40]!r}")
    for index, item in enumerate(listed):
        obs = Fields(item, path, f"virtual_obstacles[{index}]")
        cx, cy = (float(v) for v in obs.vector("centre", 2))
        obstacles.append(SemicircleObstacle(cx, cy, obs.number("radius", positive=True)))
    origin = fields.sub("origin")
    return WorldConfig(
        pool=Pool(x_min, x_max, y_min, y_max,
                  wall_height_m=pool.number("wall_height", positive=True),
                  inflation_m=pool.number("inflation", lo=0.0)),
        dock=Dock(
            back_x_m=dock.number("back_x", hi=0.0),
            half_width_m=dock.number("half_width", positive=True),
            finger_length_m=dock.number("finger_length", positive=True),
            finger_thickness_m=dock.number("finger_thickness", positive=True),
            height_m=dock.number("height", positive=True),
            face_half_width_m=dock.number("face_half_width", positive=True),
        ),
        obstacles=tuple(obstacles),
        origin=GeoOrigin(
            latitude_deg=origin.number("latitude", lo=-90, hi=90),
            longitude_deg=origin.number("longitude", lo=-180, hi=180),
            altitude_m=origin.number("altitude", 0.0),
            map_x_bearing_deg=origin.number("map_x_bearing", 0.0),
        ),
        tags=layout_from_fields(fields),
    )


def world_to_yaml(world: WorldConfig) -> dict[str, Any]:
    """Return the world.yaml mapping for `world`."""
    p, d, o = world.pool, world.dock, world.origin
    out: dict[str, Any] = {
        "pool": {"x_range": [p.x_min_m, p.x_max_m], "y_range": [p.y_min_m, p.y_max_m],
                 "wall_height": p.wall_height_m, "inflation": p.inflation_m},
        "dock": {"back_x": d.back_x_m, "half_width": d.half_width_m,
                 "finger_length": d.finger_length_m, "finger_thickness": d.finger_thickness_m,
                 "height": d.height_m, "face_half_width": d.face_half_width_m},
        "virtual_obstacles": [{"centre": [ob.centre_x_m, ob.centre_y_m], "radius": ob.radius_m}
                              for ob in world.obstacles],
        "origin": {"latitude": o.latitude_deg, "longitude": o.longitude_deg,
                   "altitude": o.altitude_m, "map_x_bearing": o.map_x_bearing_deg},
    }
    out.update(layout_to_yaml(world.tags))
    return out


def save_world(path: str | Path, world: WorldConfig) -> None:
    """Write world.yaml atomically."""
    dump_yaml(path, world_to_yaml(world))


def default_dataset_dir() -> Path:
    """Return the folder holding the default world.yaml, camera.yaml and boat.yaml.

    Looks at `$BERTH_DATASET_DIR`, then `datasets/pool` beside this package (a source
    checkout or an editable install), then `./datasets/pool`; the first that has a
    world.yaml wins, else the package-relative path is returned so the loader's error
    names it.
    """
    candidates: list[Path] = []
    env = os.environ.get("BERTH_DATASET_DIR")
    if env:
        candidates.append(Path(env))
    packaged = Path(__file__).resolve().parents[1] / "datasets" / "pool"
    candidates += [packaged, Path.cwd() / "datasets" / "pool"]
    for candidate in candidates:
        if (candidate / "world.yaml").is_file():
            return candidate
    return packaged
