"""Pose-only (ar_track_alvar) tags as what a flip does not change: the tag's position.

A planar-pose flip (IPPE's second branch, or an iterative PnP's wrong minimum) turns the
tag's normal; the tag's centre in the camera frame stays nearly where it was, since both
branches reproject to (nearly) the same corners. So the position is trusted and the
rotation is not: each tag enters as a bearing-range factor from base_link to its pinned
centre (gtsam's BearingRangeFactor3D, robust), gated on the position alone, and its
rotation only as a weak robust prior on the chosen branch when one passes the gate.
A flip then costs a weak rotation prior, never the tag.

Noise: the bearing is the centre's pixel noise over the focal length; the range error of
a PnP pose grows with range^2 / (focal x size) (depth from apparent size), px-scaled.
"""

from __future__ import annotations

import math
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from slam.config import EstimatorConfig
from slam.factors import choose_branch, robust_noise, with_mirror_branch
from slam.health import RejectReason
from slam.pose_tags import FrameTally
from tags.types import FloatArray, Pose3, TagObservation

__all__ = ["TagPositionMeasurement", "add_tag_position", "mirror_witness"]

# Pixel noise of a pose-only tag's centre and of its apparent size, px (chosen on
# development seed 1 of tools.sim's iterative-PnP and mirror alvar sources).
_CENTRE_SIGMA_PX = 4.0
_SIZE_SIGMA_PX = 0.7
# Floor of the range noise, m.
_RANGE_FLOOR_M = 0.01
# chi2(3) 99.9 %: the position gate.
_POSITION_GATE = 16.27
# A position-path tag's rotation prior is this much looser than a pose-path tag's.
_ROTATION_INFLATION = 3.0
# Keys of the pinned tag-centre landmarks: per keyframe, like the corner landmarks.
_CENTRE_KEYS_PER_FRAME = 4096


class TagPositionMeasurement:
    """One pose-only tag's centre seen from base_link, with its noise and gate.

    Args:
        observation: the tag (its first solution's translation is the measurement).
        T_map_tag: the tag's surveyed pose.
        T_base_cam: camera optical frame in base_link.
        focal_px: the camera's focal length, px.
        config: `pose_sigma_angle_gain` and the robust kernel.
    """

    def __init__(self, observation: TagObservation, T_map_tag: Pose3, T_base_cam: Pose3,
                 focal_px: float, config: EstimatorConfig) -> None:
        self.tag_id = observation.tag_id
        self.point_map = np.asarray(T_map_tag.translation(), dtype=float)
        # p_base = T_base_cam p_cam (the measured tag centre, in base_link)
        self.point_base = np.asarray(T_base_cam.transformFrom(
            observation.solutions[0].T_cam_tag.translation()), dtype=float)
        range_m = float(np.linalg.norm(observation.solutions[0].T_cam_tag.translation()))
        gain = 1.0 + config.pose_sigma_angle_gain * math.sin(observation.viewing_angle_rad)
        self.sigma_bearing_rad = _CENTRE_SIGMA_PX / focal_px * gain
        # s_r = floor + s_px r^2 / (f size)
        self.sigma_range_m = _RANGE_FLOOR_M + _SIZE_SIGMA_PX * range_m**2 / (
            focal_px * max(observation.size_m, 1e-3)) * gain
        self._config = config

    def mahalanobis_sq(self, T_pred: Pose3, P_pred: FloatArray) -> float:
        """Return d^2 of the measured centre from the one predicted at T_pred (3 dof)."""
        predicted = np.asarray(T_pred.transformTo(self.point_map), dtype=float)
        r = float(np.linalg.norm(predicted))
        # S = (s_t^2 + s_rot^2 r^2) I + diag((s_b r)^2, (s_b r)^2, s_r^2) in a ray frame;
        # isotropic bound: the largest of the measurement terms on every axis
        s_rot2 = float(np.max(np.diag(P_pred)[:3]))
        s_t2 = float(np.max(np.diag(P_pred)[3:]))
        variance = s_t2 + s_rot2 * r**2 + max((self.sigma_bearing_rad * r)**2,
                                              self.sigma_range_m**2)
        e = self.point_base - predicted
        return float(e @ e) / variance

    def add_to(self, k: int, graph: Any, values: Any, stamps: dict[int, float],
               t_s: float) -> None:
        """Add the bearing-range factor to a pinned centre landmark at keyframe k."""
        key = int(gtsam.symbol("c", k * _CENTRE_KEYS_PER_FRAME + self.tag_id))
        values.insert(key, self.point_map)
        stamps[key] = t_s
        graph.add(gtsam.PriorFactorPoint3(key, self.point_map,
                                          gtsam.noiseModel.Isotropic.Sigma(3, 1e-4)))
        range_m = float(np.linalg.norm(self.point_base))
        noise = robust_noise(gtsam.noiseModel.Diagonal.Sigmas(np.array(
            [self.sigma_bearing_rad, self.sigma_bearing_rad, self.sigma_range_m])),
            self._config.robust_kernel, self._config.robust_k)
        graph.add(gtsam.BearingRangeFactor3D(X(k), key, gtsam.Unit3(self.point_base),
                                             range_m, noise))


def mirror_witness(obs: list[TagObservation], T_pred: Pose3, P_pred: FloatArray,
                   T_base_cam: Pose3, focal_px: float, config: EstimatorConfig) -> bool:
    """Return True if some pose-only tag's centre lies where the prediction puts it.

    An ar_track_alvar bundle jump reports every tag from the camera that one tag's
    mirrored branch implies, and a flip keeps that tag's centre: so while the
    prediction is right, a jumped frame keeps one witness, its reference tag, inside
    the position gate. A frame whose every centre is off by the same amount is no
    mirror of the prediction: the prediction itself is what moved.

    Args:
        obs: the frame's tags (those without a surveyed pose or a pose are skipped).
        T_pred, P_pred: the prediction and its 6x6 covariance.
        T_base_cam: camera optical frame in base_link.
        focal_px: focal length, px.
        config: the layout and the noise settings.
    """
    return any(TagPositionMeasurement(o, config.layout.tags[o.tag_id].T_map_tag, T_base_cam,
                                      focal_px, config).mahalanobis_sq(T_pred, P_pred)
               <= _POSITION_GATE
               for o in obs if o.tag_id in config.layout and o.solutions)


def add_tag_position(k: int, t_s: float, observation: TagObservation, T_map_tag: Pose3,
                     T_base_cam: Pose3, focal_px: float, T_pred: Pose3, P_pred: FloatArray,
                     config: EstimatorConfig, graph: Any, values: Any,
                     stamps: dict[int, float], tally: FrameTally) -> None:
    """Gate a pose-only tag on its position; add its bearing-range and weak rotation factors.

    Args:
        k, t_s: keyframe index and time, s.
        observation: the pose-only tag.
        T_map_tag: its surveyed pose.
        T_base_cam: camera optical frame in base_link.
        focal_px: focal length, px.
        T_pred, P_pred: the prediction and its 6x6 covariance.
        config: noise, kernel and branch settings.
        graph, values, stamps: the frame's new factors, values and key times.
        tally: the frame's counts, updated.
    """
    measurement = TagPositionMeasurement(observation, T_map_tag, T_base_cam, focal_px, config)
    d2 = measurement.mahalanobis_sq(T_pred, P_pred)
    tally.innovations.append(math.sqrt(d2))
    if d2 > _POSITION_GATE:
        tally.reject(RejectReason.MAHALANOBIS, observation.tag_id)
        return
    measurement.add_to(k, graph, values, stamps, t_s)
    tally.accepted += 1
    mirrored = with_mirror_branch(observation, config.camera) \
        if config.pose_only_mirror_branch else observation
    choice = choose_branch(mirrored, T_map_tag, T_base_cam, T_pred, P_pred, config)
    if choice.T_map_base is None:
        return
    tally.flips += choice.index > 0
    sigmas = np.concatenate([choice.sigmas[:3] * _ROTATION_INFLATION, np.full(3, 1.0e3)])
    graph.add(gtsam.PriorFactorPose3(X(k), choice.T_map_base, robust_noise(
        gtsam.noiseModel.Diagonal.Sigmas(sigmas), config.robust_kernel, config.robust_k)))
