"""Shared fixtures for the estimator tests: the default pool, camera and rig, and
synthetic runs generated once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from slam.synthetic import FlipStyle, SyntheticConfig, SyntheticRun, make_run
from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tags.layout import TagLayout, load_tag_layout
from tags.rig import RigConfig, load_rig

POOL = Path(__file__).resolve().parents[2] / "datasets" / "pool"


@pytest.fixture(scope="session")
def layout() -> TagLayout:
    return load_tag_layout(POOL / "world.yaml")


@pytest.fixture(scope="session")
def camera() -> CameraModel:
    return CameraModel(load_camera_info(POOL / "camera.yaml"))


@pytest.fixture(scope="session")
def rig() -> RigConfig:
    return load_rig(POOL / "boat.yaml")


@pytest.fixture(scope="session")
def clean_run(layout: TagLayout, camera: CameraModel, rig: RigConfig) -> SyntheticRun:
    return make_run(layout, camera, rig, SyntheticConfig(duration_s=15.0, seed=1))


@pytest.fixture(scope="session")
def swapped_run(layout: TagLayout, camera: CameraModel, rig: RigConfig) -> SyntheticRun:
    return make_run(layout, camera, rig,
                    SyntheticConfig(duration_s=15.0, seed=1, flips=FlipStyle.SWAP))


@pytest.fixture(scope="session")
def alvar_run(layout: TagLayout, camera: CameraModel, rig: RigConfig) -> SyntheticRun:
    return make_run(layout, camera, rig,
                    SyntheticConfig(duration_s=20.0, seed=1, flips=FlipStyle.ALVAR,
                                    flip_every_s=6.0, flip_length_s=1.5))
