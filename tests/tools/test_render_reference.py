"""The renderer gives the pixels the original (unoptimised) renderer gave, noise off.

The PNGs in data/render_reference were made by the renderer as of commit cbf383f (one
open3d pass per frame half, before the row-chunked rewrite), by running this file as a
script with that tree first on the path:

    PYTHONPATH=<tree at cbf383f> python tests/tools/test_render_reference.py --write

Everything but the sensor noise is on: textures, ripples, tag shadows, exposure
schedule, vignetting, lens blur, motion blur, tone curve, and in one case sun shadows.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np
import pytest

from planning.world import load_world
from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tags.frames import pose2d_to_pose3
from tags.rig import load_rig
from tools.sim.photometric import PhotometricConfig
from tools.sim.render import Renderer
from tools.sim.shading import LightingConfig

DATASET = Path(__file__).resolve().parents[2] / "datasets" / "pool"
REFERENCE = Path(__file__).resolve().parent / "data" / "render_reference"
SIZE = (320, 180)
SEED = 7
# Same as the reference: never more than this many levels apart on more than this
# fraction of the pixels (float rounding flips a texel or a 12-bit step here and there).
MAX_MEAN_LEVELS = 0.02
MAX_LEVELS = 2
MAX_FRACTION = 5e-4


class Case(NamedTuple):
    name: str
    x_m: float
    y_m: float
    heading_rad: float
    yaw_rate_radps: float
    stamp_ns: int
    sun_shadows: bool


CASES = [
    Case("dock_ahead", 1.0, 0.1, math.pi + 0.1, 0.0, 1_000_000_000, False),
    Case("turning", 0.8, -0.6, math.pi - 0.35, 1.5, 1_066_666_667, False),
    Case("side_wall", 1.1, 1.5, 0.5 * math.pi, 0.0, 1_133_333_333, False),
    Case("behind_dock", 0.3, -2.0, math.radians(110.0), -1.0, 1_200_000_000, False),
    Case("sun_shadows", 0.8, -0.6, math.pi - 0.35, 0.0, 5_000_000_000, True),
]


def _renderer(sun_shadows: bool) -> Renderer:
    camera = CameraModel(load_camera_info(DATASET / "camera.yaml")).scaled(*SIZE)
    no_noise = dataclasses.replace(PhotometricConfig(), full_well_e=1e12, read_noise_e=0.0)
    return Renderer(load_world(DATASET / "world.yaml"), camera,
                    load_rig(DATASET / "boat.yaml").T_base_cam, seed=SEED,
                    photometric=no_noise, lighting=LightingConfig(sun_shadows=sun_shadows))


def _render(renderer: Renderer, case: Case) -> np.ndarray:
    return renderer.render(pose2d_to_pose3(case.x_m, case.y_m, case.heading_rad),
                           case.stamp_ns, case.yaw_rate_radps)


@pytest.fixture(scope="module")
def renderers() -> dict[bool, Renderer]:
    return {flag: _renderer(flag) for flag in (False, True)}


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_frame_matches_the_original_renderer(renderers: dict[bool, Renderer],
                                             case: Case) -> None:
    reference = cv2.imread(str(REFERENCE / f"{case.name}.png"), cv2.IMREAD_COLOR)
    assert reference is not None and reference.shape == (SIZE[1], SIZE[0], 3)
    frame = _render(renderers[case.sun_shadows], case)
    levels = np.abs(frame.astype(np.int16) - reference.astype(np.int16))
    assert float(levels.mean()) < MAX_MEAN_LEVELS
    assert float(np.mean(levels > MAX_LEVELS)) < MAX_FRACTION


def test_chunking_does_not_change_a_pixel(renderers: dict[bool, Renderer]) -> None:
    # Thin row chunks (and so many more tag and supersampling batches) than the default,
    # from a pose where tags are cast for a few boxes of pixels, not the whole frame.
    renderer = renderers[False]
    default = _render(renderer, CASES[0])
    chunks = renderer._chunks
    try:
        renderer._chunks = renderer.pixels.chunks(pixels=7 * SIZE[0])
        assert len(renderer._chunks) > 20
        assert np.array_equal(_render(renderer, CASES[0]), default)
    finally:
        renderer._chunks = chunks


def _write() -> None:
    REFERENCE.mkdir(parents=True, exist_ok=True)
    for case in CASES:
        path = REFERENCE / f"{case.name}.png"
        cv2.imwrite(str(path), _render(_renderer(case.sun_shadows), case),
                    [cv2.IMWRITE_PNG_COMPRESSION, 9])
        print(path, path.stat().st_size)


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit(__doc__)
    _write()
