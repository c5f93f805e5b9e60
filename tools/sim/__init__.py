"""Simulated pool runs of the thesis's rig, written as ROS bags (`berth sim`).

Map of the package:

    config.py      SimConfig, Scenario, SimSummary, the rig's TOPICS, per-subsystem seeds
    world.py       the scenario through the 3-DOF model: seeded starts, current, motors
    motion.py      planar run + wave bobbing -> continuous 6-DOF motion with exact rates
    sensors.py     IMU (noise, bias walk, turn-on bias), GPS (Gauss-Markov), drone truth
    alvar.py       ar_track_alvar emulation with the mirrored-branch "singularity" flips
    overhead.py    the overhead drone video (yellow circle, pink stern dot, green bow)
    run.py         run_simulation: everything above, rendered frames, the bag, side files
    scene.py, openwater.py, rays.py, pixels.py, shading.py, shadows.py, photometric.py,
    render.py
                   the fisheye camera renderer (ray casting the pool scene)

Names are imported lazily so that importing one module does not pull in the renderer.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["Scenario", "SimConfig", "SimSummary", "run_simulation"]

_HOME = {"Scenario": "tools.sim.config", "SimConfig": "tools.sim.config",
         "SimSummary": "tools.sim.config", "run_simulation": "tools.sim.run"}


def __getattr__(name: str) -> Any:
    """Import `name` from its module on first use (PEP 562)."""
    if name in _HOME:
        return getattr(importlib.import_module(_HOME[name]), name)
    raise AttributeError(f"module 'tools.sim' has no attribute {name!r}")
