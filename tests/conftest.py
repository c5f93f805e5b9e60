"""Fixtures shared by every test package: the default boat and world from datasets/pool."""

from __future__ import annotations

import pytest

from control.boat import BoatConfig, load_boat
from planning.world import WorldConfig, default_dataset_dir, load_world


@pytest.fixture(scope="session")
def boat() -> BoatConfig:
    return load_boat(default_dataset_dir() / "boat.yaml")


@pytest.fixture(scope="session")
def world() -> WorldConfig:
    return load_world(default_dataset_dir() / "world.yaml")
