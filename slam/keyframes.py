"""Starting the smoother: its parameters and the loose priors of a first keyframe."""

from __future__ import annotations

from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from slam.config import EstimatorConfig
from tags.types import Pose3

__all__ = ["SURFACE_KEY", "initial_priors", "new_smoother"]

SURFACE_KEY = int(gtsam.symbol("w", 0))
"""Key of the estimated surface (waterline) height in map, m (`water_plane_sigma_m`)."""


def new_smoother(config: EstimatorConfig) -> Any:
    """Return an empty IncrementalFixedLagSmoother with berth's iSAM2 settings."""
    isam_params = gtsam.ISAM2Params()
    # Camera-only guesses are poorer; relinearizing finer is what made tagslam_test
    # agree with TagSLAM to 2 mm (with the IMU it costs 1.8x CPU for nothing).
    isam_params.setRelinearizeThreshold(
        config.relinearize_threshold if config.use_imu
        else min(config.relinearize_threshold, 0.001))
    isam_params.relinearizeSkip = 1
    return gtsam.IncrementalFixedLagSmoother(config.lag_s, isam_params)


def initial_priors(k: int, t_s: float, T_map_base: Pose3, bias: Any, with_imu: bool,
                   config: EstimatorConfig) -> tuple[Any, Any, dict[int, float]]:
    """Return the factors, values and key times that start (or restart) the smoother.

    Args:
        k: the keyframe index.
        t_s: its time, s since the first keyframe.
        T_map_base: the initial pose (from a multi-tag PnP).
        bias: the IMU bias to start from (gtsam.imuBias.ConstantBias).
        with_imu: add velocity and bias states.
        config: the surface-height settings.
    """
    graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
    prior = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.1] * 3 + [0.1] * 3))
    graph.add(gtsam.PriorFactorPose3(X(k), T_map_base, prior))
    values.insert(X(k), T_map_base)
    stamps[X(k)] = t_s
    if with_imu:
        graph.add(gtsam.PriorFactorVector(V(k), np.zeros(3),
                                          gtsam.noiseModel.Isotropic.Sigma(3, 0.5)))
        graph.add(gtsam.PriorFactorConstantBias(
            B(k), bias, gtsam.noiseModel.Diagonal.Sigmas(np.array([0.1] * 3 + [0.01] * 3))))
        values.insert(V(k), np.zeros(3))
        values.insert(B(k), bias)
        stamps[V(k)] = stamps[B(k)] = t_s
    if config.surface_prior and config.water_plane_sigma_m is not None:
        graph.add(gtsam.PriorFactorVector(SURFACE_KEY, np.zeros(1), gtsam.noiseModel.
                                          Isotropic.Sigma(1, config.water_plane_sigma_m)))
        values.insert(SURFACE_KEY, np.zeros(1))
        stamps[SURFACE_KEY] = t_s
    return graph, values, stamps
