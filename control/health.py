"""How far the controller may trust an estimate: OK, DEGRADED (large covariance) or LOST.

The docking controller (control/dockctl.py) slows down on DEGRADED and holds, then backs
off, on LOST; the live runner and the closed-loop simulation classify every estimate here.
"""

from __future__ import annotations

import math
from enum import Enum

import numpy as np

from tags.types import StateEstimate

__all__ = ["Health", "estimate_health"]


class Health(Enum):
    """How much the controller may trust the estimate it is given."""

    OK = "ok"
    DEGRADED = "degraded"
    LOST = "lost"


def estimate_health(estimate: StateEstimate, degraded_sigma_m: float = 0.05) -> Health:
    """Classify an estimate: LOST if flagged lost or non-finite, DEGRADED if sigma_xy large.

    Args:
        estimate: the estimator's output.
        degraded_sigma_m: a horizontal position sigma above this is DEGRADED, m.
    """
    t = np.asarray(estimate.T_map_base.translation(), dtype=float)
    if estimate.lost or not np.all(np.isfinite(t)):
        return Health.LOST
    cov = np.asarray(estimate.covariance, dtype=float)
    if cov.shape == (6, 6) and np.all(np.isfinite(cov[3:5, 3:5])):
        sigma_xy = math.sqrt(max(0.0, float(cov[3, 3] + cov[4, 4])))
        if sigma_xy > degraded_sigma_m:
            return Health.DEGRADED
    return Health.OK
