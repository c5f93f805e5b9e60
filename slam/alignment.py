"""Align an estimate to a reference: none, yaw-only, SE(3) or Sim(3) (Umeyama, 1991).

berth's default is no alignment: the tags define the map, so any offset between the
estimate and the truth is an error to report, not a nuisance to remove. The others exist to
score trajectories from systems with their own map (visual odometry, SLAM without a
surveyed layout) and to compare with published numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from slam.errors import TrajectoryError
from slam.trajectory import Trajectory
from tags.types import FloatArray, Mat3, Vec3

__all__ = ["Alignment", "SimilarityTransform", "align", "umeyama_alignment", "yaw_alignment"]


class Alignment(Enum):
    """How the estimate is moved onto the reference before errors are taken.

    NONE: as is (berth's default: the tag map is the reference frame).
    SE2: yaw about map z plus an x, y, z translation (4 DoF, rpg_trajectory_evaluation's
        `posyaw`): what is unobservable for a gravity-aware odometry.
    SE3: rotation and translation (6 DoF, evo's `--align`).
    SIM3: rotation, translation and scale (7 DoF, evo's `--align --correct_scale`).
    """

    NONE = "none"
    SE2 = "se2"
    SE3 = "se3"
    SIM3 = "sim3"


@dataclass(frozen=True)
class SimilarityTransform:
    """x -> scale * R x + t, applied to the estimate's positions (orientations: R * R_est).

    Attributes:
        rotation: 3x3 rotation matrix R.
        translation_m: translation t, m.
        scale: scale factor (1 unless Sim(3)).
    """

    rotation: Mat3
    translation_m: Vec3
    scale: float = 1.0

    @classmethod
    def identity(cls) -> SimilarityTransform:
        """Return the transform that changes nothing."""
        return cls(np.eye(3), np.zeros(3), 1.0)

    @property
    def matrix(self) -> FloatArray:
        """The 4x4 matrix [[s R, t], [0, 1]] (evo's `alignment_transformation_sim3`)."""
        out = np.eye(4)
        out[:3, :3] = self.scale * self.rotation
        out[:3, 3] = self.translation_m
        return out

    @property
    def yaw_rad(self) -> float:
        """The rotation's heading change about z, rad."""
        return float(np.arctan2(self.rotation[1, 0], self.rotation[0, 0]))

    def apply(self, trajectory: Trajectory) -> Trajectory:
        """Return `trajectory` moved by this transform (stamps unchanged)."""
        # p' = s R p + t ; R' = R R_p  (evo: scale the path, then left-multiply SE(3)).
        positions = self.scale * trajectory.positions_xyz @ self.rotation.T + self.translation_m
        if np.array_equal(self.rotation, np.eye(3)):
            quats = trajectory.orientations_quat_xyzw
        else:
            rotated = Rotation.from_matrix(self.rotation) * Rotation.from_quat(
                trajectory.orientations_quat_xyzw)
            quats = rotated.as_quat()
        return Trajectory(trajectory.stamps_ns, positions, quats)

    def as_dict(self) -> dict[str, Any]:
        """Return the transform as JSON-ready lists."""
        return {"rotation": self.rotation.tolist(), "translation_m": self.translation_m.tolist(),
                "scale": self.scale, "yaw_deg": float(np.degrees(self.yaw_rad))}


def umeyama_alignment(source_xyz: FloatArray, target_xyz: FloatArray,
                      with_scale: bool = False) -> SimilarityTransform:
    """Return the least-squares similarity moving `source_xyz` onto `target_xyz`.

    Umeyama, "Least-squares estimation of transformation parameters between two point
    patterns", IEEE PAMI 1991 (the equations evo implements). Works in any dimension m;
    the result's rotation is m x m.

    Args:
        source_xyz: (N, m) points to move (the estimate), m.
        target_xyz: (N, m) points to reach (the reference), m.
        with_scale: also estimate the scale (Sim(m)); otherwise scale is 1 (SE(m)).

    Returns:
        The transform (for m = 2, a 2x2 rotation and 2-vector translation).

    Raises:
        TrajectoryError: if the shapes differ or the points are degenerate (collinear).
    """
    x = np.asarray(source_xyz, dtype=np.float64)
    y = np.asarray(target_xyz, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2 or len(x) == 0:
        raise TrajectoryError(f"cannot align point sets of shapes {x.shape} and {y.shape}")
    n, m = x.shape
    # Means (eq. 34, 35) and variance of the source (eq. 36).
    mean_x, mean_y = x.mean(axis=0), y.mean(axis=0)
    dx, dy = x - mean_x, y - mean_y
    sigma_x = float(np.sum(dx * dx)) / n
    # Covariance Sigma_xy = 1/n sum (y_i - mu_y)(x_i - mu_x)^T (eq. 38).
    cov_xy = dy.T @ dx / n
    u, d, vt = np.linalg.svd(cov_xy)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < m - 1:
        raise TrajectoryError(f"cannot align: the {n} positions are degenerate "
                              "(all on one line or point); use --align none")
    # S = diag(1, ..., 1, -1) when det(U) det(V) < 0, for a proper rotation (eq. 43).
    s = np.eye(m)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        s[m - 1, m - 1] = -1.0
    # R = U S V^T (eq. 40); c = tr(D S) / sigma_x^2 (eq. 42); t = mu_y - c R mu_x (eq. 41).
    rotation = u @ s @ vt
    scale = float(np.trace(np.diag(d) @ s) / sigma_x) if with_scale else 1.0
    translation = mean_y - scale * rotation @ mean_x
    return SimilarityTransform(rotation, translation, scale)


def yaw_alignment(source_xyz: FloatArray, target_xyz: FloatArray) -> SimilarityTransform:
    """Return the yaw-about-z plus xyz-translation that best moves source onto target.

    The z translation decouples from a rotation about z, so the least-squares problem splits
    into a 2-D Umeyama (Kabsch) in x, y and t_z = mean(z_target - z_source).

    Args:
        source_xyz: (N, 3) estimate positions, m.
        target_xyz: (N, 3) reference positions, m.

    Returns:
        The transform (rotation about z only, scale 1).

    Raises:
        TrajectoryError: if the xy positions are all one point.
    """
    x = np.asarray(source_xyz, dtype=np.float64)
    y = np.asarray(target_xyz, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3:
        raise TrajectoryError(f"cannot align point sets of shapes {x.shape} and {y.shape}")
    planar = umeyama_alignment(x[:, :2], y[:, :2], with_scale=False)
    rotation = np.eye(3)
    rotation[:2, :2] = planar.rotation
    translation = np.array([planar.translation_m[0], planar.translation_m[1],
                            float(np.mean(y[:, 2] - x[:, 2]))])
    return SimilarityTransform(rotation, translation, 1.0)


def align(estimate: Trajectory, reference: Trajectory,
          alignment: Alignment) -> tuple[Trajectory, SimilarityTransform]:
    """Move an associated estimate onto its reference.

    Args:
        estimate: the estimate, pose for pose with `reference` (see `associate`).
        reference: the reference.
        alignment: which transform group to fit.

    Returns:
        The moved estimate and the transform applied.

    Raises:
        TrajectoryError: if the trajectories differ in length or are degenerate.
    """
    if len(estimate) != len(reference):
        raise TrajectoryError(f"cannot align {len(estimate)} poses to {len(reference)}")
    if alignment is Alignment.NONE:
        transform = SimilarityTransform.identity()
        return estimate, transform
    if alignment is Alignment.SE2:
        transform = yaw_alignment(estimate.positions_xyz, reference.positions_xyz)
    else:
        transform = umeyama_alignment(estimate.positions_xyz, reference.positions_xyz,
                                      with_scale=alignment is Alignment.SIM3)
    return transform.apply(estimate), transform

