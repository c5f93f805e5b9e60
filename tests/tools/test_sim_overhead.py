"""The overhead drone frames: the thesis's colour blobs sit where the truth says."""

from __future__ import annotations

import math

import cv2
import numpy as np

from planning.world import default_dataset_dir, load_world
from tools.sim.overhead import (
    OverheadSettings,
    circle_position_map,
    drone_views,
    render_overhead,
)


def _centroid(mask: np.ndarray) -> np.ndarray:
    m = cv2.moments(mask.astype(np.uint8), binaryImage=True)
    return np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])


def _to_map(affine: np.ndarray, pixel: np.ndarray) -> np.ndarray:
    full = np.vstack([affine, [0.0, 0.0, 1.0]])
    return (np.linalg.inv(full) @ np.array([pixel[0], pixel[1], 1.0]))[:2]


def test_hsv_blobs_in_an_overhead_frame_give_the_boat_pose_within_a_centimetre() -> None:
    world = load_world(default_dataset_dir() / "world.yaml")
    settings = OverheadSettings()
    view = drone_views(np.array([0, 5_000_000_000]), world, settings,
                       np.random.default_rng(2))[1]
    x, y, heading = 1.1, -0.7, 2.2
    frame = render_overhead(view, world, (x, y, heading), 0.48, 0.26, settings,
                            np.random.default_rng(3))
    assert frame.shape == (settings.height_px, settings.width_px, 3)
    hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
    hue, sat, val = hsv[..., 0].astype(int), hsv[..., 1], hsv[..., 2]
    # Glare washes the pink out (the thesis: lighting made extraction harder): wide bounds.
    pink = (hue >= 140) & (hue <= 175) & (sat > 50) & (val > 150)
    green = (hue > 45) & (hue < 75) & (sat > 120) & (val > 100)
    yellow = (hue > 20) & (hue < 35) & (sat > 150) & (val > 150)
    affine = view.map_to_pixel(settings)
    stern = _to_map(affine, _centroid(pink))
    bow = _to_map(affine, _centroid(green))
    circle = _to_map(affine, _centroid(yellow))
    c, s = math.cos(heading), math.sin(heading)
    half_length = 0.24
    np.testing.assert_allclose(stern, [x - 0.75 * half_length * c, y - 0.75 * half_length * s],
                               atol=0.01)
    np.testing.assert_allclose(bow, [x + 0.625 * half_length * c, y + 0.625 * half_length * s],
                               atol=0.01)
    np.testing.assert_allclose(circle, circle_position_map(world), atol=0.01)
    measured = math.atan2(bow[1] - stern[1], bow[0] - stern[0])
    assert abs(math.remainder(measured - heading, 2 * math.pi)) < math.radians(1.0)
    # 2.8 mm per pixel: the 0.48 m hull spans about 171 px.
    np.testing.assert_allclose(np.linalg.norm(affine[:, :2], axis=1), 1.0 / 0.0028)
