"""World simulation: seeded docking starts come from where the controller docks."""

from __future__ import annotations

import numpy as np

from control.boat import BoatConfig
from planning.path import Path
from planning.world import WorldConfig
from tools.sim.config import SimConfig, Subsystem, subsystem_rngs
from tools.sim.world import MAX_DOCKING_TRIALS, _random_docking_start, simulate_world


def test_a_seeded_docking_start_that_used_to_miss_the_berth_now_docks(
        boat: BoatConfig, world: WorldConfig) -> None:
    # Seed 0's first plannable start left the default gains pinned on the dock's face.
    run = simulate_world(SimConfig(seed=0, duration_s=40.0), boat, world, subsystem_rngs(0))
    assert run.result.docked


def test_the_embedded_runs_seed_keeps_its_start(boat: BoatConfig, world: WorldConfig
                                                ) -> None:
    # datasets/pool_docking (seed 1) starts here; its first plannable draw docks.
    start, _ = _random_docking_start(world, subsystem_rngs(1)[Subsystem.START],
                                     lambda start, path: True)
    np.testing.assert_allclose(start, (1.299035, -1.367791, 0.911807), atol=1e-6)


def test_a_start_screen_that_never_docks_gives_up_after_a_bounded_number_of_tries(
        world: WorldConfig) -> None:
    tried: list[tuple[float, float, float]] = []

    def never(start: tuple[float, float, float], path: Path) -> bool:
        tried.append(start)
        return False

    first, _ = _random_docking_start(world, np.random.default_rng(3), never)
    again, _ = _random_docking_start(world, np.random.default_rng(3), lambda s, p: False)
    assert len(tried) == MAX_DOCKING_TRIALS
    assert first == tried[-1] == again
