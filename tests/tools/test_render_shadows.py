"""The shadow bands' lookup grid leaves out only points a band multiplies by exactly 1.

`ShadowBands.factor` runs each band's exact test on the points of the grid cells that
list the band. The reference below is the test run on every point of the batch (the
renderer before the grid, whose pixels `test_render_exact.py` hashes); the two must agree
bit for bit on points scattered over and around every band.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from planning.world import load_world
from tools.sim.photometric import PhotometricConfig
from tools.sim.shadows import ShadowBands, ShadowStrip, make_tag_shadows

F32Array = npt.NDArray[np.float32]
REACH_M = 0.6


def _every_point_factor(points_map: F32Array, normals_map: F32Array,
                  shadows: tuple[ShadowStrip, ...]) -> F32Array:
    """Return the fraction of light reaching each point (1 = unshadowed).

    A band darkens points within 2 cm of its surface plane (and 0.6 m of its origin) whose
    normal faces the same way; its edges ramp linearly over the penumbra.

    Args:
        points_map: (3, N) surface points, one row per component, m.
        normals_map: (3, N) unit surface normals, one row per component.
        shadows: the bands.
    """
    light = np.ones(points_map.shape[1], dtype=np.float32)
    if points_map.shape[1] == 0:
        return light
    # The points' bounding box: a band whose reach misses it costs nothing more.
    low, high = points_map.min(axis=1), points_map.max(axis=1)
    for strip in shadows:
        c = strip.rows
        if np.any((c.high < low) | (c.low > high)):
            continue
        normal, origin, axis = c.normal, c.origin, c.axis
        # The plane's axis first (it rules out all but one wall), then the others on
        # what is left.
        rows = np.flatnonzero(np.abs(points_map[axis] - origin[axis]) < c.depth_m)
        for other in {0, 1, 2} - {axis}:
            rows = rows[np.abs(np.take(points_map[other], rows) - origin[other]) < c.reach_m]
        if rows.size == 0:
            continue
        # Row-wise gathers: numpy picks columns of a (3, N) block far slower.
        offset = np.take(points_map, rows, axis=1) - origin[:, None]
        keep = ((np.abs(normal @ offset) < 0.02)
                & (normal @ np.take(normals_map, rows, axis=1) > 0.9)
                & (np.abs(c.along @ offset) < REACH_M))
        rows, offset = rows[keep], np.take(offset, np.flatnonzero(keep), axis=1)
        across = np.abs(c.across @ offset)
        # Coverage 1 inside, 0 outside, linear across a penumbra centred on the edge.
        coverage = np.clip((strip.half_width_m - across) / strip.penumbra_m + 0.5, 0.0, 1.0)
        light[rows] *= (1.0 - strip.depth * coverage).astype(np.float32)
    return light


def _points_round_the_bands(strips: tuple[ShadowStrip, ...], seed: int
                            ) -> tuple[F32Array, F32Array]:
    # Per band: points on its plane (and up to 3 cm off it) out to beyond its reach and
    # half width, with its normal or a tilted one; plus points anywhere in the pool.
    rng = np.random.default_rng(seed)
    points, normals = [], []
    for strip in strips:
        c = strip.rows
        count = 4000
        along = rng.uniform(-0.8, 0.8, count)
        across = rng.uniform(-1.0, 1.0, count) * (strip.half_width_m + strip.penumbra_m + 0.1)
        off = rng.uniform(-0.03, 0.03, count)
        points.append(c.origin[:, None] + c.along[:, None] * along + c.across[:, None] * across
                      + c.normal[:, None] * off)
        tilt = rng.normal(0.0, 0.3, (3, count))
        normal = c.normal[:, None] + tilt * (rng.uniform(size=count) < 0.3)
        normals.append(normal / np.linalg.norm(normal, axis=0))
    points.append(rng.uniform([[-0.6], [-2.6], [-0.1]], [[2.1], [2.6], [0.5]], (3, 4000)))
    normals.append(np.repeat(np.array([[1.0], [0.0], [0.0]]), 4000, axis=1))
    return (np.concatenate(points, axis=1).astype(np.float32),
            np.concatenate(normals, axis=1).astype(np.float32))


def test_the_grid_gives_every_point_the_light_the_full_test_gives() -> None:
    world = load_world("datasets/pool/world.yaml")
    for seed in (3, 7):
        strips = make_tag_shadows(world.tags, np.random.default_rng(seed),
                                  PhotometricConfig(shadow_fraction=0.6))
        bands = ShadowBands(strips)
        points, normals = _points_round_the_bands(strips, seed)
        expected = _every_point_factor(points, normals, strips)
        assert np.mean(expected < 1.0) > 0.2, "the points must sample the bands' edges"
        # In batches, as the renderer calls it (a band is skipped by a batch's box).
        for batch in np.array_split(np.arange(points.shape[1]), 7):
            got = bands.factor(points[:, batch], normals[:, batch])
            assert np.array_equal(got.view(np.uint32), expected[batch].view(np.uint32))
