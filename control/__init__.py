"""control: the boat's 3-DOF model, motors, docking controllers and closed-loop simulation.

Modules:
    boat         BoatConfig / MotorModel from boat.yaml
    dynamics     the thesis's model in FLU (derivatives, RK4 step, allocation, cg <-> base)
    motor        throttle <-> thrust (dead zone, right-motor asymmetry, battery sag)
    state        PlanarState, the record controllers consume
    controllers  path-following and forward-angle controllers, CONTROLLERS registry
    dockctl      the default docking controller (slip-aware course law, drift, hold)
    drift        DriftObserver: the water's drift from the model vs the ground velocity
    hold         holding the docked pose against a drift; hold_limit, the physical bound
    simulate     simulate_closed_loop, SimResult, SimMetrics
    contact      hull-wall contact of the simulation (pool walls, dock blocks)
    docking      run_docking: plan + controller + simulation in one call
    sysid        fit drag D1..D5 and motor gains to poses + commands (output error)
    shooting     the multiple-shooting problem sysid solves
"""

from control.controllers import CONTROLLERS, Controller, make_controller
from control.docking import DockingRun, run_docking
from control.errors import ControlError
from control.simulate import SimMetrics, SimResult, compute_metrics, simulate_closed_loop
from control.state import PlanarState

__all__ = ["CONTROLLERS", "ControlError", "Controller", "DockingRun", "PlanarState",
           "SimMetrics", "SimResult", "compute_metrics", "make_controller", "run_docking",
           "simulate_closed_loop"]
