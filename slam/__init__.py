"""slam: berth's estimators (factor graph, EKF and PnP baselines), their health records,
and tag-map estimation.

    config = EstimatorConfig(layout=..., camera=..., rig=...)
    estimator = make_estimator("fg", config)   # or ESTIMATORS["fg"](config)
"""

from slam.config import EstimatorConfig, GpsOrigin, Mode, RobustKernel, TagFactorKind
from slam.estimator import ESTIMATORS, Estimator, make_estimator
from slam.health import EstimatorHistory, RejectReason, UpdateReport

__all__ = [
    "ESTIMATORS",
    "Estimator",
    "EstimatorConfig",
    "EstimatorHistory",
    "GpsOrigin",
    "Mode",
    "RejectReason",
    "RobustKernel",
    "TagFactorKind",
    "UpdateReport",
    "make_estimator",
]
