"""Calibrate the camera extrinsics T_base_cam and the camera-truth time offset from truth.

Every camera frame with a multi-tag PnP pose T_map_cam_i at stamp t_i, paired with the
drone (or simulated) truth T_map_base at the same instant, measures the extrinsics once:

    X_i(dt) = T_map_base(t_i + dt)^-1 * T_map_cam_i          (one sample of T_base_cam)

Time convention (as slam.association): t_truth = t_camera + dt, i.e. `time_offset_s` is
added to the camera stamps to put them on the truth clock.

T_base_cam is the robust SE(3) Karcher mean of the samples: single-tag IPPE flips give
samples that are wrong by tens of degrees, so frames whose residual exceeds the median by
more than k scaled MADs are dropped and the mean recomputed until the inlier set is stable.
The time offset minimises the spread of the samples: with the wrong dt the base pose is
taken at the wrong instant and the samples smear along the boat's motion. A grid over
+-search finds the basin, then a bounded Brent search on the fixed inlier set refines it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
import numpy.typing as npt
from scipy.optimize import minimize_scalar

from slam.association import DEFAULT_MAX_GAP_S, interpolate_trajectory
from slam.errors import EstimatorError
from slam.trajectory import Trajectory
from tags.types import FloatArray, Pose3

__all__ = [
    "CameraFix",
    "ExtrinsicsConfig",
    "ExtrinsicsResult",
    "estimate_extrinsics",
    "robust_pose_mean",
]

BoolArray = npt.NDArray[np.bool_]

_MAD_TO_SIGMA = 1.4826
"""MAD of a normal variable times this is its standard deviation."""


@dataclass(frozen=True)
class CameraFix:
    """One camera pose in the map from multi-tag PnP.

    Attributes:
        stamp_ns: exposure time on the camera clock, ns.
        T_map_cam: camera optical frame in map.
        rms_px: RMS reprojection error of the PnP solution, px.
        tags: number of tags in the solution.
    """

    stamp_ns: int
    T_map_cam: Pose3
    rms_px: float
    tags: int = 1


@dataclass(frozen=True)
class ExtrinsicsConfig:
    """Settings of the extrinsics and time-offset estimate.

    Attributes:
        search_s: half width of the time-offset search window, s (0: dt fixed at 0).
        step_s: grid step of the time-offset search, s.
        mad_k: a frame is an outlier if its residual exceeds the median by mad_k scaled MADs.
        min_translation_m: floor of the translation rejection threshold, m (noise-free data
            would otherwise reject frames that are off by rounding).
        min_rotation_deg: floor of the rotation rejection threshold, deg.
        rotation_scale_m: length that turns a rotation residual (rad) into metres in the
            time-offset cost, m (1 m: 1 deg weighs as much as 17 mm).
        max_rms_px: frames whose PnP RMS reprojection error is above this are not used, px.
        max_gap_s: the longest truth gap interpolated across, s.
        min_frames: fewest inlier frames accepted.
    """

    search_s: float = 0.5
    step_s: float = 0.02
    mad_k: float = 3.0
    min_translation_m: float = 0.002
    min_rotation_deg: float = 0.1
    rotation_scale_m: float = 1.0
    max_rms_px: float = 3.0
    max_gap_s: float = DEFAULT_MAX_GAP_S
    min_frames: int = 5

    def __post_init__(self) -> None:
        if self.search_s < 0 or self.step_s <= 0 or self.mad_k <= 0 or self.min_frames < 1:
            raise EstimatorError(
                f"bad extrinsics settings: search_s {self.search_s}, step_s {self.step_s}, "
                f"mad_k {self.mad_k}, min_frames {self.min_frames}")


@dataclass(frozen=True)
class ExtrinsicsResult:
    """Calibrated camera extrinsics and camera-truth time offset.

    Attributes:
        T_base_cam: camera optical frame in base_link.
        time_offset_s: dt with t_truth = t_camera + dt, s.
        frames_used: inlier frames the mean is computed from.
        frames_rejected: frames dropped as outliers (flipped PnP, high RMS px).
        frames_unmatched: frames outside the truth (or in a truth gap) at dt.
        residual_translation_m: median |t_i - t_mean| of the inliers, m.
        residual_rotation_deg: median rotation angle between inlier samples and the mean, deg.
    """

    T_base_cam: Pose3
    time_offset_s: float
    frames_used: int
    frames_rejected: int
    frames_unmatched: int
    residual_translation_m: float
    residual_rotation_deg: float


@dataclass(frozen=True)
class _Fit:
    mean: Pose3
    inliers: BoolArray
    translation_m: FloatArray
    rotation_rad: FloatArray


def _residuals(mean: Pose3, samples: Sequence[Pose3]) -> tuple[FloatArray, FloatArray]:
    """Return |t_i - t_mean| (m) and angle(R_mean^T R_i) (rad) of every sample."""
    r_mean = np.asarray(mean.rotation().matrix())
    t_mean = np.asarray(mean.translation())
    rotations = np.array([np.asarray(s.rotation().matrix()) for s in samples]).reshape(-1, 3, 3)
    translations = np.array([np.asarray(s.translation()) for s in samples]).reshape(-1, 3)
    # angle = acos((trace(R_mean^T R_i) - 1) / 2)
    traces = np.einsum("ij,nij->n", r_mean, rotations)
    angles = np.arccos(np.clip(0.5 * (traces - 1.0), -1.0, 1.0))
    return np.linalg.norm(translations - t_mean, axis=1), angles


def _medoid(samples: Sequence[Pose3], rotation_scale_m: float) -> Pose3:
    """Return the sample with the least median distance to all others (a robust seed)."""
    rotations = np.array([np.asarray(s.rotation().matrix()) for s in samples]).reshape(-1, 3, 3)
    translations = np.array([np.asarray(s.translation()) for s in samples]).reshape(-1, 3)
    # angle_ij = acos((trace(R_i^T R_j) - 1) / 2); trace(R_i^T R_j) = sum(R_i * R_j)
    traces = np.einsum("nij,mij->nm", rotations, rotations)
    angles = np.arccos(np.clip(0.5 * (traces - 1.0), -1.0, 1.0))
    dist = np.linalg.norm(translations[:, None, :] - translations[None, :, :], axis=2)
    cost = np.median(np.hypot(dist, rotation_scale_m * angles), axis=1)
    return samples[int(np.argmin(cost))]


def _karcher_mean(samples: Sequence[Pose3], start: Pose3, iterations: int = 30) -> Pose3:
    """Return the SE(3) Karcher mean of the samples by Gauss-Newton from `start`."""
    mean = start
    for _ in range(iterations):
        # xi = (1/N) sum_i Log(mean^-1 X_i);  mean <- mean * Exp(xi)
        xi = np.mean([gtsam.Pose3.Logmap(mean.between(s)) for s in samples], axis=0)
        mean = mean.compose(gtsam.Pose3.Expmap(xi))
        if float(np.linalg.norm(xi)) < 1e-12:
            break
    return mean


def _robust_fit(samples: Sequence[Pose3], config: ExtrinsicsConfig,
                keep: BoolArray | None = None) -> _Fit:
    """Karcher mean with iterative k-MAD rejection; `keep` fixes the inlier set instead."""
    if keep is not None:
        chosen = [s for s, k in zip(samples, keep, strict=True) if k]
        mean = _karcher_mean(chosen, _medoid(chosen, config.rotation_scale_m))
        t_res, r_res = _residuals(mean, samples)
        return _Fit(mean, keep, t_res, r_res)
    mean = _medoid(samples, config.rotation_scale_m)
    inliers = np.ones(len(samples), dtype=bool)
    t_floor, r_floor = config.min_translation_m, math.radians(config.min_rotation_deg)
    for round_index in range(20):
        t_res, r_res = _residuals(mean, samples)
        # outlier: r_i > median(r) + max(floor, k * 1.4826 * MAD(r)), MAD over the inliers
        new = np.ones(len(samples), dtype=bool)
        for res, floor in ((t_res, t_floor), (r_res, r_floor)):
            ref = res[inliers]
            median = float(np.median(ref))
            mad = float(np.median(np.abs(ref - median)))
            new &= res <= median + max(floor, config.mad_k * _MAD_TO_SIGMA * mad)
        if np.count_nonzero(new) < config.min_frames:
            break
        if np.array_equal(new, inliers) and round_index > 0:
            break
        inliers = new
        chosen = [s for s, k in zip(samples, inliers, strict=True) if k]
        mean = _karcher_mean(chosen, mean)
    t_res, r_res = _residuals(mean, samples)
    return _Fit(mean, inliers, t_res, r_res)


def robust_pose_mean(samples: Sequence[Pose3], config: ExtrinsicsConfig | None = None
                     ) -> tuple[Pose3, BoolArray]:
    """Return the robust SE(3) mean of pose samples and the inlier mask.

    Args:
        samples: poses of one frame in another, each a noisy measurement of the same pose.
        config: rejection settings (`mad_k`, floors, `min_frames`).

    Raises:
        EstimatorError: with fewer than `min_frames` samples.
    """
    config = config or ExtrinsicsConfig()
    if len(samples) < config.min_frames:
        raise EstimatorError(f"{len(samples)} pose samples, need {config.min_frames}")
    fit = _robust_fit(samples, config)
    return fit.mean, fit.inliers


def _samples_at(fixes: Sequence[CameraFix], truth: Trajectory, offset_s: float,
                max_gap_s: float) -> tuple[list[Pose3], BoolArray]:
    """Return X_i = T_map_base(t_i + dt)^-1 T_map_cam_i for frames inside the truth."""
    stamps = np.array([f.stamp_ns for f in fixes], dtype=np.int64) + np.int64(
        round(offset_s * 1e9))
    base_at, valid = interpolate_trajectory(truth, stamps, max_gap_s)
    matched = [f for f, v in zip(fixes, valid, strict=True) if v]
    return [base_at.pose(j).between(f.T_map_cam) for j, f in enumerate(matched)], valid


def estimate_extrinsics(
    fixes: Sequence[CameraFix], truth: Trajectory, config: ExtrinsicsConfig | None = None,
) -> ExtrinsicsResult:
    """Estimate T_base_cam and the camera-truth time offset from PnP poses and truth.

    Args:
        fixes: camera poses in map (multi-tag PnP), stamps increasing, camera clock.
        truth: T_map_base over time, truth clock.
        config: search and rejection settings.

    Returns:
        The extrinsics, the offset dt (t_truth = t_camera + dt) and inlier statistics.

    Raises:
        EstimatorError: if fewer than `min_frames` frames match the truth at every offset.
    """
    config = config or ExtrinsicsConfig()
    usable = [f for f in fixes if f.rms_px <= config.max_rms_px]
    high_rms = len(fixes) - len(usable)
    if len(usable) < config.min_frames:
        raise EstimatorError(f"{len(usable)} usable camera poses (of {len(fixes)}; "
                             f"RMS <= {config.max_rms_px} px), need {config.min_frames}")
    need = max(config.min_frames, math.ceil(0.5 * len(usable)))

    def spread(offset_s: float) -> tuple[float, _Fit | None, BoolArray | None]:
        samples, valid = _samples_at(usable, truth, offset_s, config.max_gap_s)
        if len(samples) < need:
            return math.inf, None, None
        fit = _robust_fit(samples, config)
        # cost = median_i sqrt(|dt_i|^2 + (L * angle_i)^2): the robust spread of X_i(dt)
        combined = np.hypot(fit.translation_m, config.rotation_scale_m * fit.rotation_rad)
        return float(np.median(combined)), fit, valid

    best_offset = 0.0
    if config.search_s > 0:
        grid = np.arange(-config.search_s, config.search_s + 0.5 * config.step_s,
                         config.step_s)
        costs = [spread(float(t))[0] for t in grid]
        if not np.any(np.isfinite(costs)):
            raise EstimatorError(f"no time offset within +-{config.search_s} s matches "
                                 f"{need} of {len(usable)} camera poses to the truth")
        best = int(np.argmin(costs))
        best_offset = float(grid[best])
        _, fit, valid = spread(best_offset)
        if fit is not None and valid is not None:
            # Refine on the inlier set of the best grid point held fixed: the cost is then
            # smooth in dt (a changing inlier set would make it jump).
            frame_inliers = np.zeros(len(usable), dtype=bool)
            frame_inliers[np.flatnonzero(valid)[fit.inliers]] = True

            def mean_square(offset_s: float) -> float:
                samples, now_valid = _samples_at(usable, truth, offset_s, config.max_gap_s)
                keep = frame_inliers[now_valid]
                if np.count_nonzero(keep) < config.min_frames:
                    return math.inf
                fixed = _robust_fit(samples, config, keep)
                # cost = mean over inliers of |dt_i|^2 + (L * angle_i)^2
                sq = fixed.translation_m ** 2 + (config.rotation_scale_m
                                                 * fixed.rotation_rad) ** 2
                return float(np.mean(sq[keep]))

            lo, hi = best_offset - config.step_s, best_offset + config.step_s
            result = minimize_scalar(mean_square, bounds=(lo, hi), method="bounded",
                                     options={"xatol": 1e-5})
            if math.isfinite(float(result.fun)):
                best_offset = float(result.x)
    _, fit, valid = spread(best_offset)
    if fit is None or valid is None:
        raise EstimatorError(f"{len(usable)} camera poses, fewer than {need} match the "
                             f"truth at offset {best_offset:+.3f} s")
    inl = fit.inliers
    return ExtrinsicsResult(
        T_base_cam=fit.mean,
        time_offset_s=best_offset,
        frames_used=int(np.count_nonzero(inl)),
        frames_rejected=int(len(inl) - np.count_nonzero(inl)) + high_rms,
        frames_unmatched=int(len(valid) - np.count_nonzero(valid)),
        residual_translation_m=float(np.median(fit.translation_m[inl])),
        residual_rotation_deg=math.degrees(float(np.median(fit.rotation_rad[inl]))),
    )
