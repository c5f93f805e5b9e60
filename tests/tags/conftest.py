"""Shared fixtures for the tags tests: the pool camera, rendered scenes, real-data paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tags.layout import TagLayout, TagSpec
from tags.synthetic import SyntheticTag, random_tag_scene, render_tags, textured_background
from tags.types import Corners, Image

ROOT = Path(__file__).resolve().parents[2]
REALDATA = ROOT / ".." / "shared" / "realdata"
PHOTOS = REALDATA / "swatbotics_apriltag" / "mapping_feb_2014"


@pytest.fixture(scope="session")
def pool_camera() -> CameraModel:
    """The default world's 160-degree fisheye, 1280x720."""
    return CameraModel(load_camera_info(ROOT / "datasets" / "pool" / "camera.yaml"))


def layout_of(tags: list[SyntheticTag]) -> TagLayout:
    """A layout whose map frame is the camera frame of the rendered scene."""
    return TagLayout("tag36h11", {t.tag_id: TagSpec(t.tag_id, t.size_m, t.T_cam_tag)
                                  for t in tags})


@pytest.fixture(scope="session")
def fisheye_scenes(pool_camera: CameraModel
                   ) -> list[tuple[Image, dict[int, Corners], list[SyntheticTag]]]:
    """Three rendered fisheye frames, ten tags each, up to 78 degrees off axis."""
    scenes = []
    for seed in range(3):
        rng = np.random.default_rng(seed)
        tags = random_tag_scene(pool_camera, rng, 10, max_off_axis_deg=78.0)
        image, truth = render_tags(pool_camera, tags, textured_background(1280, 720, rng),
                                   noise_std=2.0, rng=rng, blur_sigma_px=0.5)
        scenes.append((image, truth, tags))
    return scenes
