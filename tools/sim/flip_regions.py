"""Where ar_track_alvar's reported poses flip: annular sectors around the dock mouth.

Drawn once per seed and world (`make_flip_regions` for the independent mode,
`make_bundle_flip_regions` for bundles); `tools.sim.alvar` and the docking fast camera
(`tools.docking.camera`) flip a tag's reported branch while the camera is inside one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planning.world import WorldConfig
from tags.layout import TagSpec

__all__ = ["FlipRegion", "make_bundle_flip_regions", "make_flip_regions", "rear_tag"]


@dataclass(frozen=True)
class FlipRegion:
    """Where one tag's reported pose flips: an annular sector around the dock mouth.

    Attributes:
        tag_id: the tag that flips there.
        range_min_m, range_max_m: distance band of the camera from the map origin, m.
        bearing_min_rad, bearing_max_rad: bearing band (atan2(y, x) of the camera), rad.
        hold_s: once started, the flip lasts at least this long while the tag is seen, s.
    """

    tag_id: int
    range_min_m: float
    range_max_m: float
    bearing_min_rad: float
    bearing_max_rad: float
    hold_s: float

    def contains(self, x_m: float, y_m: float) -> bool:
        """Return True if the camera at (x, y) in map is inside the region."""
        distance = math.hypot(x_m, y_m)
        bearing = math.atan2(y_m, x_m)
        return (self.range_min_m <= distance <= self.range_max_m
                and self.bearing_min_rad <= bearing <= self.bearing_max_rad)



def rear_tag(world: WorldConfig) -> TagSpec:
    """Return the tag nearest the centre of the dock's back wall (the thesis's "rear tag")."""
    back = np.array([world.dock.back_x_m, 0.0])
    return min(world.tags, key=lambda spec: float(np.linalg.norm(
        np.asarray(spec.T_map_tag.translation())[:2] - back)))


def _signature_band(world: WorldConfig, rng: np.random.Generator) -> FlipRegion:
    """Return the thesis's signature region: the rear tag over a band across the approach."""
    rear = rear_tag(world)
    centre_range = float(rng.uniform(1.0, 1.5))
    width = float(rng.uniform(0.3, 0.45))
    return FlipRegion(rear.tag_id, centre_range - 0.5 * width, centre_range + 0.5 * width,
                      math.radians(-50.0), math.radians(50.0), float(rng.uniform(1.5, 3.0)))


def make_flip_regions(world: WorldConfig, rng: np.random.Generator, extra_regions: int = 3
                      ) -> tuple[FlipRegion, ...]:
    """Draw the flip regions of a world for one seed.

    The first region is the thesis's signature case: the rear tag flipping over a band at
    a fixed distance from the dock, across the approach. The others pick random tags,
    distance bands and bearing sectors in the pool side of the map.

    Args:
        world: the pool and tag layout.
        rng: the flip-region generator.
        extra_regions: how many random regions to add after the rear-tag band.
    """
    regions = [_signature_band(world, rng)]
    tag_ids = sorted(spec.tag_id for spec in world.tags)
    for _ in range(extra_regions):
        tag_id = int(tag_ids[int(rng.integers(len(tag_ids)))])
        r0 = float(rng.uniform(0.6, 2.2))
        w = float(rng.uniform(0.2, 0.4))
        b0 = float(rng.uniform(math.radians(-70.0), math.radians(70.0)))
        half = 0.5 * float(rng.uniform(math.radians(20.0), math.radians(45.0)))
        regions.append(FlipRegion(tag_id, r0, r0 + w, b0 - half, b0 + half,
                                  float(rng.uniform(1.0, 3.0))))
    return tuple(regions)


def make_bundle_flip_regions(world: WorldConfig, rng: np.random.Generator,
                             extra_regions: int = 8) -> tuple[FlipRegion, ...]:
    """Draw the flip regions of a world for one seed in bundle mode.

    Every region's reference is the rear tag (the thesis's "rotation around the rear AR
    tag"): the signature band across the approach at a fixed distance, as in
    `make_flip_regions`, then `extra_regions` wider annular sectors on the pool side, so
    that a run spends several seconds (10-25 % of the time the rear tag is seen on the
    approach) inside jump episodes.

    Args:
        world: the pool and tag layout.
        rng: the flip-region generator.
        extra_regions: how many random sectors to add after the signature band.
    """
    regions = [_signature_band(world, rng)]
    for _ in range(extra_regions):
        r0 = float(rng.uniform(0.3, 1.9))
        w = float(rng.uniform(0.3, 0.6))
        b0 = float(rng.uniform(math.radians(-60.0), math.radians(60.0)))
        half = 0.5 * float(rng.uniform(math.radians(40.0), math.radians(80.0)))
        regions.append(FlipRegion(regions[0].tag_id, r0, r0 + w, b0 - half, b0 + half,
                                  float(rng.uniform(2.0, 4.0))))
    return tuple(regions)
