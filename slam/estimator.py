"""The estimator interface every localizer implements, and the registry that names them."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

from slam.config import EstimatorConfig
from slam.health import EstimatorHistory, UpdateReport
from slam.trajectory import Trajectory
from tags.types import (
    GpsFix,
    ImuSample,
    OdometryMeasurement,
    StateEstimate,
    TagObservation,
    TruthPose,
)

__all__ = ["ESTIMATORS", "Estimator", "make_estimator"]


class Estimator(Protocol):
    """A localizer fed time-ordered sensor records; outputs base_link in map."""

    def add_imu(self, sample: ImuSample) -> None:
        """Add one IMU sample (IMU frame)."""

    def add_tags(self, stamp_ns: int, observations: Sequence[TagObservation]) -> UpdateReport:
        """Process one camera frame's tag observations (possibly none)."""

    def add_gps(self, fix: GpsFix) -> None:
        """Add a GNSS fix (may be ignored)."""

    def add_truth(self, truth: TruthPose) -> None:
        """Add a drone ground-truth pose (offline smoothing; may be ignored)."""

    def add_odometry(self, measurement: OdometryMeasurement) -> None:
        """Add one odometry message (nav_msgs/Odometry; may be ignored)."""

    def latest(self) -> StateEstimate | None:
        """Return the IMU-rate estimate predicted from the latest solution."""

    def finish(self) -> Trajectory:
        """End the run; return the causal (ONLINE) or smoothed (SMOOTHER) trajectory."""

    @property
    def history(self) -> EstimatorHistory:
        """Per-frame update records."""


def _factor_graph(config: EstimatorConfig) -> Estimator:
    from slam.graph import FactorGraphEstimator

    return FactorGraphEstimator(config)


def _ekf(config: EstimatorConfig) -> Estimator:
    from slam.baselines import EkfEstimator

    return EkfEstimator(config)


def _pnp(config: EstimatorConfig) -> Estimator:
    from slam.baselines import PnpEstimator

    return PnpEstimator(config)


ESTIMATORS: dict[str, Callable[[EstimatorConfig], Estimator]] = {
    "fg": _factor_graph,
    "ekf": _ekf,
    "pnp": _pnp,
}
"""Estimator name (`--estimator`) -> constructor."""


def make_estimator(name: str, config: EstimatorConfig) -> Estimator:
    """Build the estimator registered under `name`.

    Raises:
        EstimatorError: for an unknown name.
    """
    from slam.errors import EstimatorError

    try:
        factory = ESTIMATORS[name]
    except KeyError as exc:
        raise EstimatorError(f"unknown estimator {name!r}; choose from "
                             f"{', '.join(sorted(ESTIMATORS))}") from exc
    return factory(config)
