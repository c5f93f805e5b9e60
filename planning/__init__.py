"""planning: pool and dock geometry, paths, and planners chosen by name.

Modules:
    world     WorldConfig from world.yaml; default_dataset_dir
    path      Path (arc length, curvature, closest point, look-ahead), CSV, straight/circle
    apf       the thesis's artificial potential field planner ("apf")
    grid      least-cost grid search over the same field, no local minima ("grid")
    planners  Planner protocol, PLANNERS registry, plan_path
"""

from planning.errors import PlanningError, PlanningFailedError
from planning.path import Path, circle_path, straight_path
from planning.planners import PLANNERS, Planner, plan_path

__all__ = ["PLANNERS", "Path", "Planner", "PlanningError", "PlanningFailedError",
           "circle_path", "plan_path", "straight_path"]
