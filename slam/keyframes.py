"""Starting the smoother (its parameters, a first keyframe's loose priors) and the
per-keyframe priors that are not sensor measurements: the surface and drone truth."""

from __future__ import annotations

from collections import deque
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from slam.config import EstimatorConfig
from slam.factors import surface_height_factor, truth_fused_at, water_surface_prior
from slam.smoother import FixedLagSmoother, GtsamFixedLagSmoother
from slam.trajectory import Trajectory
from tags.types import Pose3, TruthPose

__all__ = ["SURFACE_KEY", "add_surface_factors", "fused_truth_intervals", "initial_priors",
           "new_smoother", "truth_prior"]

SURFACE_KEY = int(gtsam.symbol("w", 0))
"""Key of the estimated surface (waterline) height in map, m (`water_plane_sigma_m`)."""


def new_smoother(config: EstimatorConfig) -> FixedLagSmoother | GtsamFixedLagSmoother:
    """Return an empty fixed-lag smoother (`slam.smoother`) with berth's iSAM2 settings."""
    isam_params = gtsam.ISAM2Params()
    # Camera-only guesses are poorer; relinearizing finer is what made tagslam_test
    # agree with TagSLAM to 2 mm (with the IMU it costs 1.8x CPU for nothing).
    isam_params.setRelinearizeThreshold(
        config.relinearize_threshold if config.use_imu
        else min(config.relinearize_threshold, 0.001))
    isam_params.relinearizeSkip = 1
    if config.surface_prior and config.water_plane_sigma_m is not None:
        return GtsamFixedLagSmoother(config.lag_s, isam_params)
    return FixedLagSmoother(config.lag_s, isam_params)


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


def add_surface_factors(k: int, t_s: float, T_pred: Pose3, config: EstimatorConfig,
                        graph: Any, stamps: dict[int, float]) -> None:
    """Add keyframe k's planar surface prior (and the surface height's factor), if any."""
    if config.surface_prior and config.water_plane_sigma_m is None:
        graph.add(water_surface_prior(X(k), T_pred, config))
    elif config.surface_prior:
        # The surface height is a variable of its own, kept in the window.
        graph.add(water_surface_prior(X(k), T_pred, config, hold_height=False))
        graph.add(surface_height_factor(X(k), SURFACE_KEY, config))
        stamps[SURFACE_KEY] = t_s


def truth_prior(k: int, stamp_ns: int, start_ns: int, truth: deque[TruthPose],
                config: EstimatorConfig) -> Any:
    """Return a truth PriorFactorPose3 for keyframe k, or None; drops truth now too old.

    Args:
        k, stamp_ns: the keyframe and its stamp, ns.
        start_ns: the first keyframe's stamp (segments count from it), ns.
        truth: queued truth poses, oldest first (consumed from the left).
        config: `truth_max_dt_s`, segments and sigmas.
    """
    while truth and truth[0].stamp_ns < stamp_ns - config.truth_max_dt_s * 1e9:
        truth.popleft()
    if not truth or abs(truth[0].stamp_ns - stamp_ns) * 1e-9 > config.truth_max_dt_s \
            or not truth_fused_at(stamp_ns, start_ns, config.truth_fusion_segments_s):
        return None
    sigmas = np.array([config.truth_sigma_rad] * 3 + [config.truth_sigma_m] * 3)
    return gtsam.PriorFactorPose3(X(k), truth[0].T_map_base,
                                  gtsam.noiseModel.Diagonal.Sigmas(sigmas))


def fused_truth_intervals(stamps_ns: list[int], start_ns: int | None,
                          segment_s: float | None) -> list[tuple[int, int]]:
    """Return closed [first, last] stamp intervals of fused truth, one per segment."""
    intervals: list[tuple[int, int]] = []
    last_segment = -1
    for stamp in stamps_ns:
        segment = -1 if segment_s is None or start_ns is None else \
            int((stamp - start_ns) * 1e-9 // segment_s)
        if intervals and (segment_s is None or last_segment == segment):
            intervals[-1] = (intervals[-1][0], stamp)
        else:
            intervals.append((stamp, stamp))
        last_segment = segment
    return intervals


def batch_solution(graph: Any, values: Any, online_ns: list[int], online_poses: list[Pose3]
                   ) -> Trajectory:
    """Return the whole-run Levenberg-Marquardt solution of a run's factors as a trajectory.

    Args:
        graph, values: every factor and initial value of the run.
        online_ns, online_poses: the causal estimates X(0..), the optimisation's start.
    """
    # Start the whole-run optimisation from the causal estimates, not the predictions.
    initial = gtsam.Values(values)
    for i, pose in enumerate(online_poses):
        initial.update(X(i), pose)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(20)
    result = gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()
    return Trajectory.from_poses(online_ns, [result.atPose3(X(i))
                                             for i in range(len(online_poses))])
