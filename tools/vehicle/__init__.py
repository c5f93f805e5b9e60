"""vehicle: the MAVLink vehicle simulator behind `berth vehicle-sim`.

Modules:
    camera     the fast camera model (tag corners through the lens, with noise) and the
               UDP channel that carries its frames to `berth live --source sim`
    autopilot  an ArduRover-like MAVLink endpoint over berth's boat dynamics and motors
"""

from tools.vehicle.autopilot import VehicleSim, VehicleSimConfig
from tools.vehicle.camera import FastCamera, project_tags

__all__ = ["FastCamera", "VehicleSim", "VehicleSimConfig", "project_tags"]
