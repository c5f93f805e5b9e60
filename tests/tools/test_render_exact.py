"""Speed-ups of the renderer change no pixel: frames hash as the renderer before them did.

`data/render_exact_sha256.json` holds the SHA-256 of 640x360 frames (the reference test's
poses, seed 7, the realistic sensor with its noise), and of the float32 radiance of three
of them, rendered by commit 30f27e6, before the issue-13 speed-ups. Unlike
`test_render_reference.py` there is no tolerance: the speed-ups reorder no float
operation, so every pixel must come out bit for bit the same. The hashes
depend on numpy's, OpenCV's and open3d's arithmetic; after upgrading one of them (and
checking `test_render_reference.py`, which has a tolerance, still passes) rewrite them:

    python tests/tools/test_render_exact.py --write
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest

from planning.world import load_world
from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tags.frames import pose2d_to_pose3
from tags.rig import load_rig
from tests.tools.test_render_reference import CASES, DATASET, Case
from tools.sim.render import Renderer
from tools.sim.shading import LightingConfig

HASHES = Path(__file__).resolve().parent / "data" / "render_exact_sha256.json"
SIZE = (640, 360)
SEED = 7


def _renderer(sun_shadows: bool) -> Renderer:
    camera = CameraModel(load_camera_info(DATASET / "camera.yaml")).scaled(*SIZE)
    return Renderer(load_world(DATASET / "world.yaml"), camera,
                    load_rig(DATASET / "boat.yaml").T_base_cam, seed=SEED,
                    lighting=LightingConfig(sun_shadows=sun_shadows))


def _digest(renderer: Renderer, case: Case) -> str:
    image = renderer.render(pose2d_to_pose3(case.x_m, case.y_m, case.heading_rad),
                            case.stamp_ns, case.yaw_rate_radps)
    return hashlib.sha256(image.tobytes()).hexdigest()


def _radiance_digest(renderer: Renderer, case: Case) -> str:
    # The float32 radiance before the sensor: a change of a few ulps that the 8-bit
    # pixels round away still changes it.
    radiance = renderer.radiance(pose2d_to_pose3(case.x_m, case.y_m, case.heading_rad),
                                 case.stamp_ns)
    return hashlib.sha256(radiance.tobytes()).hexdigest()


@pytest.fixture(scope="module")
def renderers() -> dict[bool, Renderer]:
    return {flag: _renderer(flag) for flag in (False, True)}


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_frame_is_bit_identical_to_the_renderer_before_the_speed_ups(
        renderers: dict[bool, Renderer], case: Case) -> None:
    expected = json.loads(HASHES.read_text())[case.name]
    assert _digest(renderers[case.sun_shadows], case) == expected


@pytest.mark.parametrize("case", CASES[::2], ids=[c.name for c in CASES[::2]])
def test_radiance_is_bit_identical_to_the_renderer_before_the_speed_ups(
        renderers: dict[bool, Renderer], case: Case) -> None:
    expected = json.loads(HASHES.read_text())[f"{case.name}_radiance"]
    assert _radiance_digest(renderers[case.sun_shadows], case) == expected


def _write() -> None:
    hashes = json.loads(HASHES.read_text())
    renderers = {flag: _renderer(flag) for flag in (False, True)}
    for case in CASES:
        hashes[case.name] = _digest(renderers[case.sun_shadows], case)
    for case in CASES[::2]:
        hashes[f"{case.name}_radiance"] = _radiance_digest(renderers[case.sun_shadows], case)
    HASHES.write_text(json.dumps(hashes, indent=1) + "\n")
    print(HASHES)


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit(__doc__)
    _write()
