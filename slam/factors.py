"""The functional core of the factor graph: tag-pose measurement math, gating, noise
models and the native GTSAM factors built from them. Pure functions, no estimator state.

Tangent conventions are gtsam's: a Pose3 error is Logmap(T_a^-1 T_b) = (rot, trans) in
the body frame of T_a.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

from slam.config import EstimatorConfig, GpsOrigin, RobustKernel
from slam.errors import EstimatorError
from tags.camera import CameraModel
from tags.errors import CameraModelError
from tags.types import FloatArray, Pose3, TagObservation, TagPoseSolution, Vec3

__all__ = [
    "POSE_ONLY_INIT_FACTOR",
    "BranchChoice",
    "CornerCamera",
    "base_pose_from_tag",
    "calibration_of",
    "choose_branch",
    "corner_camera",
    "corner_factor_type",
    "corner_gate_px",
    "corner_noise",
    "corner_projection_factor",
    "frame_pose_from_branches",
    "imu_params",
    "map_position_from_geodetic",
    "pnp_base_pose",
    "pose_innovation",
    "pose_measurement_sigmas",
    "prediction_sigmas",
    "robust_noise",
    "surface_height_factor",
    "tilt_from_specific_force",
    "truth_fused_at",
    "water_surface_prior",
    "with_mirror_branch",
]

_EARTH_RADIUS_M = 6378137.0
POSE_ONLY_INIT_FACTOR = 4.0
"""Multiplier of init_max_rms_px for a frame of pose-only (ar_track_alvar) tags: their
synthesized corners disagree by the detector's pose noise (a few px)."""


def calibration_of(camera: CameraModel) -> Any:
    """Return the gtsam calibration equivalent to a CameraModel (`CameraModel.to_gtsam`).

    Equidistant maps to `Cal3Fisheye` (same Kannala-Brandt polynomial as OpenCV);
    plumb_bob to `Cal3DS2` (k1, k2, p1, p2). Any non-zero term Cal3DS2 lacks (k3, the
    rational k4..k6) is refused, however small: `corner_camera` then undistorts instead.

    Raises:
        EstimatorError: for lenses gtsam's native factors cannot represent.
    """
    try:
        return camera.to_gtsam()
    except CameraModelError as err:
        raise EstimatorError(str(err)) from err


def imu_params(config: EstimatorConfig) -> Any:
    """Return PreintegrationCombinedParams from the rig (gravity 9.80665 m/s^2 along -z).

    Noise densities are boat.yaml's continuous-time values; T_base_imu is body_P_sensor.
    """
    from tags.frames import GRAVITY_MPS2

    noise = config.rig.imu
    params = gtsam.PreintegrationCombinedParams.MakeSharedU(GRAVITY_MPS2)
    eye = np.eye(3)
    params.setAccelerometerCovariance(eye * noise.accel_noise_density**2)
    params.setGyroscopeCovariance(eye * noise.gyro_noise_density**2)
    # Integration error of the preintegration itself: tiny, keeps the covariance proper.
    params.setIntegrationCovariance(eye * 1e-8)
    params.setBiasAccCovariance(eye * noise.accel_random_walk**2)
    params.setBiasOmegaCovariance(eye * noise.gyro_random_walk**2)
    params.setBodyPSensor(config.rig.T_base_imu)
    return params


def robust_noise(base: Any, kernel: RobustKernel, k: float) -> Any:
    """Wrap a gtsam noise model in the chosen M-estimator (width k in sigmas)."""
    m = gtsam.noiseModel.mEstimator
    if kernel is RobustKernel.NONE:
        return base
    estimator: Any
    if kernel is RobustKernel.CAUCHY:
        estimator = m.Cauchy.Create(k)
    elif kernel is RobustKernel.DCS:
        estimator = m.DCS.Create(k)
    elif kernel is RobustKernel.GEMAN_MCCLURE:
        estimator = m.GemanMcClure.Create(k)
    else:
        estimator = m.Huber.Create(k)
    return gtsam.noiseModel.Robust.Create(estimator, base)


def base_pose_from_tag(T_map_tag: Pose3, T_cam_tag: Pose3, T_base_cam: Pose3) -> Pose3:
    """Return the base pose implied by one tag pose measurement.

    Args:
        T_map_tag: the tag's surveyed pose.
        T_cam_tag: the measured tag pose in the camera optical frame.
        T_base_cam: camera optical frame in base_link.

    Returns:
        T_map_base.
    """
    # T_map_base = T_map_tag * T_cam_tag^-1 * T_base_cam^-1
    return T_map_tag.compose(T_cam_tag.inverse()).compose(T_base_cam.inverse())


def pose_measurement_sigmas(range_m: float, size_m: float, viewing_angle_rad: float,
                            config: EstimatorConfig) -> FloatArray:
    """Return the 6 sigmas (rot rad x3, trans m x3) of a tag-derived base pose.

    IPPE's orientation error grows with range over tag size (fewer pixels across the
    tag) and with obliquity; it levers into the base position by the range.

    Args:
        range_m: camera to tag centre, m.
        size_m: tag side, m.
        viewing_angle_rad: tag normal to line of sight, rad.
        config: the noise constants.
    """
    # gain = 1 + g sin(angle); s_rot = (a + b r / size) gain; s_t = c gain + r s_rot
    gain = 1.0 + config.pose_sigma_angle_gain * math.sin(viewing_angle_rad)
    s_rot = (config.pose_sigma_rot_rad
             + config.pose_sigma_rot_per_ratio * range_m / max(size_m, 1e-3)) * gain
    s_trans = config.pose_sigma_trans_m * gain + range_m * s_rot
    return np.array([s_rot] * 3 + [s_trans] * 3)


def pose_innovation(T_pred: Pose3, T_meas: Pose3) -> FloatArray:
    """Return the tangent-space difference of a measured pose from a predicted one."""
    # e = Log(T_pred^-1 T_meas)
    return np.asarray(gtsam.Pose3.Logmap(T_pred.between(T_meas)), dtype=float)


@dataclass(frozen=True)
class BranchChoice:
    """The IPPE branch chosen for one tag and its gating numbers.

    Attributes:
        index: index into `observation.solutions` (0 = best reprojection), or -1 if none.
        T_map_base: the base pose implied by that branch.
        sigmas: its 6 measurement sigmas.
        mahalanobis_sq: squared Mahalanobis distance of each branch (same order).
        ambiguous: both branches pass the gate, so the prediction cannot tell them apart.
    """

    index: int
    T_map_base: Pose3 | None
    sigmas: FloatArray
    mahalanobis_sq: tuple[float, ...]
    ambiguous: bool


def choose_branch(observation: TagObservation, T_map_tag: Pose3, T_base_cam: Pose3,
                  T_pred: Pose3 | None, P_pred: FloatArray | None,
                  config: EstimatorConfig) -> BranchChoice:
    """Pick the IPPE branch consistent with the predicted pose, or none.

    Without a prediction only the best branch of an unambiguous tag is usable. With one,
    every branch is gated on d^2 = e^T (P_pred + R)^-1 e; the smallest passing d^2 wins,
    and if the tag is ambiguous (ratio above the limit) while both branches pass, the
    prediction cannot resolve it and none is used.

    Args:
        observation: the tag, solutions best first.
        T_map_tag: its surveyed pose.
        T_base_cam: camera in base_link.
        T_pred: predicted T_map_base, or None before initialisation.
        P_pred: 6x6 covariance of the prediction (gtsam tangent order), or None.
        config: gating and noise settings.
    """
    sigmas = pose_measurement_sigmas(observation.range_m, observation.size_m,
                                     observation.viewing_angle_rad, config)
    candidates = [base_pose_from_tag(T_map_tag, s.T_cam_tag, T_base_cam)
                  for s in observation.solutions]
    ambiguous_ratio = observation.ambiguity_ratio > config.max_ambiguity_ratio
    if T_pred is None or P_pred is None:
        if ambiguous_ratio:
            return BranchChoice(-1, None, sigmas, (), True)
        return BranchChoice(0, candidates[0], sigmas, (), False)
    S = P_pred + np.diag(sigmas**2)
    S_inv = np.linalg.inv(S)
    d2 = []
    for T in candidates:
        e = pose_innovation(T_pred, T)
        # d^2 = e^T S^-1 e
        d2.append(float(e @ S_inv @ e))
    passing = [i for i, d in enumerate(d2) if d <= config.mahalanobis_gate]
    if not passing:
        return BranchChoice(-1, None, sigmas, tuple(d2), False)
    if ambiguous_ratio and len(passing) > 1:
        return BranchChoice(-1, None, sigmas, tuple(d2), True)
    best = min(passing, key=lambda i: d2[i])
    return BranchChoice(best, candidates[best], sigmas, tuple(d2), False)


def corner_noise(sigma_px: float, kernel: RobustKernel, robust_k: float) -> Any:
    """Return the (robust) isotropic 2-D pixel noise model of a corner measurement."""
    return robust_noise(gtsam.noiseModel.Isotropic.Sigma(2, sigma_px), kernel, robust_k)


@dataclass(frozen=True)
class CornerCamera:
    """The lens as the corner factors see it.

    Attributes:
        calibration: a gtsam Cal3Fisheye, Cal3DS2 or (with `undistort`) Cal3_S2.
        undistort: measured corners are first undistorted and re-expressed as ideal
            pinhole pixels K [x_n, y_n, 1] (for lenses gtsam cannot represent natively,
            e.g. plumb_bob with k3); the factor is then a plain pinhole projection.
        camera: the original lens.
    """

    calibration: Any
    undistort: bool
    camera: CameraModel

    def measurement_px(self, corners_px: FloatArray) -> FloatArray:
        """Return the Nx2 pixels the factors measure for raw corners."""
        if not self.undistort:
            return np.asarray(corners_px, dtype=float)
        normalized = self.camera.undistort_points(corners_px)
        K = self.camera.K
        # u = fx x_n + s y_n + u0;  v = fy y_n + v0
        return np.column_stack([K[0, 0] * normalized[:, 0] + K[0, 1] * normalized[:, 1]
                                + K[0, 2], K[1, 1] * normalized[:, 1] + K[1, 2]])


def corner_camera(camera: CameraModel) -> CornerCamera:
    """Return the native corner-factor model of a lens (undistorting if needed)."""
    try:
        return CornerCamera(calibration_of(camera), False, camera)
    except EstimatorError:
        K = camera.K
        return CornerCamera(gtsam.Cal3_S2(K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]), True,
                            camera)


def prediction_sigmas(P_pred: FloatArray) -> tuple[float, float]:
    """Return the largest rotation and translation sigmas of a 6x6 covariance (rad, m)."""
    variances = np.diag(P_pred)
    return math.sqrt(float(variances[:3].max())), math.sqrt(float(variances[3:].max()))


def corner_gate_px(floor_px: float, sigmas: tuple[float, float], range_m: float,
                   focal_px: float) -> float:
    """Return the corner-innovation gate of a tag: a floor, widened by the prediction.

    A pose error of (dtheta, dt) moves a tag at range r by about f (dtheta + dt / r)
    pixels; the gate is the floor plus three such sigmas.

    Args:
        floor_px: the gate with a perfect prediction, px.
        sigmas: the prediction's `prediction_sigmas` (rad, m), once per frame.
        range_m: camera to tag, m.
        focal_px: focal length, px.
    """
    sigma_rot, sigma_trans = sigmas
    # gate = floor + 3 f (s_rot + s_t / r)
    return floor_px + 3.0 * focal_px * (sigma_rot + sigma_trans / max(range_m, 0.1))


def corner_factor_type(calibration: Any) -> Any:
    """Return the native projection factor class of a calibration (choose it once)."""
    if isinstance(calibration, gtsam.Cal3Fisheye):
        return gtsam.GenericProjectionFactorCal3Fisheye
    if isinstance(calibration, gtsam.Cal3DS2):
        return gtsam.GenericProjectionFactorCal3DS2
    return gtsam.GenericProjectionFactorCal3_S2


def corner_projection_factor(pixel: FloatArray, noise: Any, pose_key: int, point_key: int,
                             calibration: Any, T_base_cam: Pose3 | None = None) -> Any:
    """Return the native reprojection factor of one tag corner seen from pose X.

    With `T_base_cam` the camera offset enters as body_P_sensor, so the factor acts on
    T_map_base directly; without it X is T_map_cam. Cheirality failures return a large
    constant error rather than throwing.

    Args:
        pixel: measured corner, in the calibration's pixels (see CornerCamera).
        noise: from `corner_noise`.
        pose_key, point_key: keys of X and of the corner landmark.
        calibration: Cal3Fisheye, Cal3DS2 or Cal3_S2.
        T_base_cam: camera optical frame in base_link, or None.
    """
    pixel_2 = np.asarray(pixel, dtype=float).reshape(2)
    factor_type = corner_factor_type(calibration)
    if T_base_cam is None:
        return factor_type(pixel_2, noise, pose_key, point_key, calibration, False, False)
    return factor_type(pixel_2, noise, pose_key, point_key, calibration, False, False,
                       T_base_cam)


def water_surface_prior(pose_key: int, T_pred: Pose3, config: EstimatorConfig,
                        hold_height: bool = True) -> Any:
    """Return a soft prior holding base_link on the water: z, roll and pitch only.

    The mean keeps the predicted heading and x, y, whose sigmas are large, so only
    height (heave) and tilt are constrained.

    Args:
        pose_key: key of T_map_base.
        T_pred: the predicted T_map_base (its heading and x, y are the prior's mean).
        config: base_height_m and the sigmas.
        hold_height: False leaves z free too (the height is then tied to an estimated
            surface by `surface_height_factor`).
    """
    heading = float(T_pred.rotation().yaw())
    t = np.asarray(T_pred.translation(), dtype=float)
    mean = gtsam.Pose3(gtsam.Rot3.Ypr(heading, 0.0, 0.0),
                       np.array([t[0], t[1], config.base_height_m]))
    free = 1.0e3
    sigmas = np.array([config.tilt_sigma_rad, config.tilt_sigma_rad, free,
                       free, free, config.heave_sigma_m if hold_height else free])
    return gtsam.PriorFactorPose3(pose_key, mean, gtsam.noiseModel.Diagonal.Sigmas(sigmas))


def surface_height_factor(pose_key: int, plane_key: int, config: EstimatorConfig) -> Any:
    """Return a factor tying base_link's height to an estimated surface height h (1-vector).

    The error is z(T_map_base) - h - base_height_m with sigma `heave_sigma_m`.
    """
    base_height_m = config.base_height_m

    def error(this: Any, values: Any, jacobians: list[FloatArray] | None) -> FloatArray:
        T = values.atPose3(this.keys()[0])
        height = float(values.atVector(this.keys()[1])[0])
        # e = t_z - h - b; d t / d xi = [0, R] in gtsam's (rot, trans) tangent
        if jacobians is not None:
            jacobians[0] = np.concatenate([np.zeros(3), np.asarray(T.rotation().matrix())[2]]
                                          ).reshape(1, 6)
            jacobians[1] = np.array([[-1.0]])
        return np.array([float(T.translation()[2]) - height - base_height_m])

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, config.heave_sigma_m),
                              [pose_key, plane_key], error)


def map_position_from_geodetic(latitude_deg: float, longitude_deg: float, altitude_m: float,
                               origin: GpsOrigin) -> Vec3:
    """Return a WGS-84 position in map (local tangent plane, fine over a few km).

    Returns:
        (x, y, z) in map, m.
    """
    lat0 = math.radians(origin.latitude_deg)
    # east = R dlon cos(lat0); north = R dlat (equirectangular)
    east = _EARTH_RADIUS_M * math.radians(longitude_deg - origin.longitude_deg) * math.cos(lat0)
    north = _EARTH_RADIUS_M * math.radians(latitude_deg - origin.latitude_deg)
    bearing = math.radians(origin.map_x_bearing_deg)
    # map x points along the bearing (clockwise from north); y = z x x is 90 deg CCW of it.
    x = east * math.sin(bearing) + north * math.cos(bearing)
    y = -east * math.cos(bearing) + north * math.sin(bearing)
    return np.array([x, y, altitude_m - origin.altitude_m])


def truth_fused_at(stamp_ns: int, start_ns: int, segment_s: float | None) -> bool:
    """Return True if truth at this stamp is fused (even segment) rather than held out."""
    if segment_s is None:
        return True
    return int(((stamp_ns - start_ns) * 1e-9) // segment_s) % 2 == 0


def pnp_base_pose(observations: list[TagObservation], config: EstimatorConfig,
                  require_unambiguous: bool = True) -> tuple[Pose3, float] | None:
    """Return T_map_base from a frame's multi-tag PnP, or None if it is not trustworthy.

    A single tag must be unambiguous (ratio below the limit) to be trusted when
    `require_unambiguous`; several tags constrain the flip together.

    Returns:
        (T_map_base, RMS reprojection px) or None.
    """
    from tags.pose import solve_multi_tag_pnp

    known = [o for o in observations if o.tag_id in config.layout]
    if not known:
        return None
    if (require_unambiguous and len(known) == 1
            and known[0].ambiguity_ratio > config.max_ambiguity_ratio):
        return None
    solved = solve_multi_tag_pnp(known, config.layout, config.camera)
    if solved is None:
        return None
    T_map_cam, rms_px = solved
    return T_map_cam.compose(config.rig.T_base_cam.inverse()), rms_px


def tilt_from_specific_force(accel_base_mps2: Vec3) -> tuple[float, float]:
    """Return (roll, pitch) rad of a body at rest from its accelerometer (gravity up).

    At rest f_base = R_map_base^T (0, 0, g).
    """
    fx, fy, fz = (float(v) for v in accel_base_mps2)
    # roll = atan2(fy, fz); pitch = atan2(-fx, sqrt(fy^2 + fz^2))
    return math.atan2(fy, fz), math.atan2(-fx, math.hypot(fy, fz))


def with_mirror_branch(observation: TagObservation, camera: CameraModel) -> TagObservation:
    """Return a pose-only observation with the other IPPE branch added as second solution.

    ar_track_alvar reports one pose per tag, sometimes the mirrored (flipped) branch.
    Its corners, synthesized from that pose, are nearly the true corners precisely when
    the flip is the planar ambiguity, so IPPE on them recovers the other branch as a
    candidate; the gate then picks whichever agrees with the prediction. The
    reprojection errors are set equal (ratio 1), as the synthesized corners cannot
    tell the branches apart: only the prediction may choose.
    """
    from dataclasses import replace

    from tags.pose import solve_tag_ippe

    if observation.corners_measured or len(observation.solutions) != 1:
        return observation
    reported = observation.solutions[0]
    for solution in solve_tag_ippe(observation.corners_px, observation.size_m, camera):
        # The branch that is not the reported pose (rotations differ by the mirror).
        angle = np.linalg.norm(gtsam.Rot3.Logmap(
            reported.T_cam_tag.rotation().between(solution.T_cam_tag.rotation())))
        if angle > 0.05:
            mirror = TagPoseSolution(solution.T_cam_tag, reported.reprojection_rms_px)
            return replace(observation, solutions=(reported, mirror))
    return observation


def frame_pose_from_branches(chosen: list[tuple[TagObservation, Pose3]],
                             config: EstimatorConfig) -> tuple[Pose3, float] | None:
    """Return T_map_base from a multi-tag PnP on the chosen tags' corners.

    Measured corners are used as they are; pose-only tags' corners are synthesized from
    their chosen branch.

    Args:
        chosen: (observation, T_cam_tag of its chosen branch) per tag, in the layout.
        config: layout, camera and rig.

    Returns:
        (T_map_base, RMS corner reprojection px), or None if PnP fails.
    """
    from dataclasses import replace

    from tags.pose import project_tag_corners, solve_multi_tag_pnp

    synthesized = []
    for obs, T_cam_tag in chosen:
        if obs.corners_measured:
            synthesized.append(replace(obs, solutions=(TagPoseSolution(T_cam_tag, 0.0),)))
            continue
        pixels = project_tag_corners(config.camera, T_cam_tag, obs.size_m)
        if not np.all(np.isfinite(pixels)):
            continue
        synthesized.append(replace(obs, corners_px=pixels,
                                   solutions=(TagPoseSolution(T_cam_tag, 0.0),)))
    if len(synthesized) < 2:
        return None
    solved = solve_multi_tag_pnp(synthesized, config.layout, config.camera)
    if solved is None:
        return None
    return solved[0].compose(config.rig.T_base_cam.inverse()), solved[1]
