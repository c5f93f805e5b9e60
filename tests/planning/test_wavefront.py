"""The wavefront planner: reaches the dock from everywhere, aligned, clear of the walls."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning.apf import ApfPlanner
from planning.errors import PlanningFailedError
from planning.wavefront import WavefrontPlanner
from planning.world import default_dataset_dir, load_world

WORLD = load_world(default_dataset_dir() / "world.yaml")


@pytest.fixture(scope="module")
def planner() -> WavefrontPlanner:
    return WavefrontPlanner(WORLD)


def _starts() -> list[tuple[float, float, float]]:
    rng = np.random.default_rng(11)
    out = [(0.3, 2.2, -math.pi / 2), (0.3, -2.2, math.pi / 2), (1.8, 0.0, 0.0),
           (0.6, 0.05, math.pi), (0.5, 0.2, 0.0)]
    while len(out) < 40:
        x, y = float(rng.uniform(0.3, 1.8)), float(rng.uniform(-2.3, 2.3))
        out.append((x, y, float(rng.uniform(-math.pi, math.pi))))
    return out


def test_every_start_reaches_the_dock_along_its_axis(planner: WavefrontPlanner) -> None:
    for start in _starts():
        path = planner.plan(*start)
        assert path.end_pose[:2] == pytest.approx((0.0, 0.0), abs=1e-9)
        assert abs(math.remainder(path.end_pose[2] - math.pi, 2 * math.pi)) < 1e-6
        # The last 0.25 m (the hull entering the slot) lies on the axis, heading pi.
        tail = path.s_m > path.length_m - 0.25
        assert np.max(np.abs(path.y_m[tail])) < 0.01
        assert np.max(np.abs(np.remainder(path.heading_rad[tail], 2 * math.pi) - math.pi)) < 0.05


def test_paths_from_seaward_turn_sharply_only_where_the_boat_must_spin(
        planner: WavefrontPlanner) -> None:
    # A moving hull turns no tighter than ~0.45 m (control/dockctl.py): corners up to
    # spin_turn_rad are filleted, sharper ones stay sharp (the boat stops and spins), and
    # none doubles back (a cusp: the boat would reverse onto its own track).
    p = planner.params
    sharp_corners = 0
    for start in _starts():
        if start[0] < p.approach_m and abs(start[1]) < p.corridor_half_width_m:
            continue
        path = planner.plan(*start)
        sharp = np.abs(path.curvature_1pm) > 1 / 0.03
        sharp[path.s_m <= 0.05] = False
        edges = np.flatnonzero(np.diff(sharp.astype(int)))
        for lo, hi in zip(edges[::2], edges[1::2], strict=False):
            turn = abs(math.remainder(path.heading_rad[hi + 1] - path.heading_rad[lo], 2 * math.pi))
            assert p.spin_turn_rad - 0.05 < turn < math.radians(170), (start, turn)
            sharp_corners += 1
    assert sharp_corners > 0


def test_seaward_paths_enter_the_corridor_only_on_the_axis(planner: WavefrontPlanner) -> None:
    p = planner.params
    for start in _starts():
        if start[0] < p.approach_m and abs(start[1]) < p.corridor_half_width_m:
            continue
        path = planner.plan(*start)
        # The fillet at A may use up to half the final leg; the rest is the axis.
        inside = (path.x_m < 0.5 * p.approach_m - p.cell_m) & (
            np.abs(path.y_m) < p.corridor_half_width_m)
        assert np.max(np.abs(path.y_m[inside])) < 0.01


def test_no_free_cell_is_stranded(planner: WavefrontPlanner) -> None:
    free = planner.clearance_m >= planner.params.hard_clearance_m
    corridor_free = free & ~planner._wave_blocked
    assert np.all(np.isfinite(planner._distance[corridor_free]))
    assert corridor_free.sum() > 0.5 * free.sum()


def test_succeeds_where_the_apf_stalls(planner: WavefrontPlanner) -> None:
    with pytest.raises(PlanningFailedError):
        ApfPlanner(WORLD).plan(0.0, 2.3)
    path = planner.plan(0.3, 2.3, math.pi)
    assert path.end_pose[:2] == pytest.approx((0.0, 0.0), abs=1e-9)
