"""Docking in a drift: the controller's hold keeps the berth against a lateral current."""

from __future__ import annotations

import math

import pytest

from control.boat import load_boat
from control.controllers import make_docking_controller
from control.dockctl import DockController
from planning.world import default_dataset_dir, load_world
from tools.docking.loop import LoopConfig, run_loop
from tools.docking.montecarlo import hold_bound, passive_drift_limit_mps

DATASET = default_dataset_dir()
WORLD = load_world(DATASET / "world.yaml")
BOAT = load_boat(DATASET / "boat.yaml")
# A development start and seed (3) in 1.2 cm/s of drift across the dock axis: before the
# drift observer and the hold, the boat docked and was carried onto the finger.
START = (1.2, 0.3, 2.5)
CROSS_DRIFT_MPS = (0.0, 0.012)


def _controller() -> DockController:
    # Truth in the loop: built as run_loop builds it (no velocity filter on the true state).
    controller = make_docking_controller("dock", BOAT, 0.05, exact_state=True)
    assert isinstance(controller, DockController)
    return controller


def _run(controller: DockController) -> dict[str, object]:
    config = LoopConfig(START, estimator="truth", current_mps=CROSS_DRIFT_MPS, seed=3,
                        duration_s=60.0)
    return run_loop(config, WORLD, BOAT, controller=controller).metrics


def test_dock_controller_holds_the_berth_in_a_lateral_drift() -> None:
    controller = _controller()
    metrics = _run(controller)
    assert metrics["success"], metrics["failure_cause"]
    assert metrics["final_position_error_m"] < 0.05
    # The drift estimate it held with is the water's.
    assert controller.observer.current_xy_mps == pytest.approx(CROSS_DRIFT_MPS, abs=0.004)


def test_without_the_hold_the_drift_carries_the_boat_out_of_the_berth() -> None:
    controller = _controller()
    controller.hold = None
    metrics = _run(controller)
    assert metrics["docked"] and not metrics["success"]
    assert metrics["final_position_error_m"] > 0.05


def test_hold_bound_counts_the_runs_a_perfect_controller_could_hold() -> None:
    passive = passive_drift_limit_mps(BOAT)
    # 10 s of passive drift across 10 cm: (m / D2) acosh(e^(2 tol D2 / m)) / T.
    assert passive == pytest.approx(BOAT.mass_kg / BOAT.drag[1]
                                    * math.acosh(math.exp(0.1 * BOAT.drag[1] / BOAT.mass_kg))
                                    / 10.0)
    runs = [{"current_mps": [0.0, 0.005], "success": True},     # slow: anyone holds it
            {"current_mps": [0.0, passive + 0.005], "success": False},  # needs the dynamic hold
            {"current_mps": [0.0, 0.099], "success": False},    # beyond the thrusters
            {"current_mps": [-0.099, 0.004], "success": False}]  # along the axis: weathervane
    bound = hold_bound(runs, BOAT)
    assert [b["starts"] for b in bound["bins"]] == [2, 1, 1]
    assert [b["static"] for b in bound["bins"]] == [2, 0, 0]
    assert [b["dynamic"] for b in bound["bins"]] == [2, 1, 0]
    assert bound["dynamic_rate"] == pytest.approx(0.75)
