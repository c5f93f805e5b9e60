"""Pose covariances between gtsam's order and frame and ROS's (pure functions).

gtsam orders a Pose3 covariance [rotation, translation] in the body tangent space; ROS
messages carry (x, y, z, rot x, rot y, rot z) in the parent frame. The reader and the
writers of estimates both convert through these two.
"""

from __future__ import annotations

import numpy as np

from tags.types import FloatArray, Pose3

__all__ = ["covariance_gtsam_from_ros", "covariance_ros_from_gtsam"]


def covariance_ros_from_gtsam(covariance: FloatArray, T_map_base: Pose3) -> FloatArray:
    """Map a gtsam Pose3 covariance (body tangent, rotation first) to ROS's 6x6 order.

    ROS orders (x, y, z, rot x, rot y, rot z) in the parent frame. gtsam retracts as
    t' = t + R dt and R' = R Exp(dw), so the parent-frame perturbations are R dt and R dw.
    NaN (unknown) becomes all zeros, ROS's mark for an unknown covariance.

    Args:
        covariance: 6x6, gtsam order [dw, dt] in the body frame.
        T_map_base: the pose the covariance belongs to.

    Returns:
        6x6 covariance in ROS order, parent frame.
    """
    cov = np.asarray(covariance, dtype=float)
    if not np.all(np.isfinite(cov)):
        return np.zeros((6, 6))
    R = np.asarray(T_map_base.rotation().matrix())
    # [dp; dtheta] = J [dw; dt] with J = [[0, R], [R, 0]]; Sigma_ros = J Sigma J^T.
    J = np.zeros((6, 6))
    J[:3, 3:] = R
    J[3:, :3] = R
    return np.asarray(J @ cov @ J.T)


def covariance_gtsam_from_ros(covariance_ros: FloatArray, T_map_base: Pose3) -> FloatArray:
    """Invert `covariance_ros_from_gtsam`; an all-zero covariance becomes NaN (unknown).

    Args:
        covariance_ros: 6x6 (or 36 values) in ROS order, parent frame.
        T_map_base: the pose the covariance belongs to.

    Returns:
        6x6 covariance in gtsam order [dw, dt], body frame.
    """
    cov = np.asarray(covariance_ros, dtype=float).reshape(6, 6)
    if not np.any(cov):
        return np.full((6, 6), np.nan)
    R = np.asarray(T_map_base.rotation().matrix())
    J = np.zeros((6, 6))
    J[:3, 3:] = R
    J[3:, :3] = R
    # J is orthogonal, so its inverse is J^T.
    return np.asarray(J.T @ cov @ J)
