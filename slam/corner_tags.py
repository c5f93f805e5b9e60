"""The corner path of the tag factors: predicted corners, the reprojection gate, and the
projection factors on pinned corner landmarks.

The landmark bookkeeping (which corner keys are still inside the smoother's window) is
the only state, held by `CornerLandmarks`; the rest are pure functions.
"""

from __future__ import annotations

import math
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from slam.config import EstimatorConfig
from slam.factors import CornerCamera, corner_factor_type, corner_noise
from tags.camera import CameraModel
from tags.types import FloatArray, Pose3, TagObservation

__all__ = ["CornerLandmarks", "corner_rms_px", "predict_corners_px"]

# Tight enough that the surveyed corners do not move, loose enough for iSAM2's conditioning.
_LANDMARK_SIGMA_M = 1.0e-4
# Landmark keys per frame when they are not shared (tag ids below 4096).
_MAX_TAG_CORNERS = 4 * 4096


def predict_corners_px(observations: list[TagObservation], corners_map: dict[int, FloatArray],
                       T_map_cam: Pose3, camera: CameraModel) -> dict[int, FloatArray]:
    """Return each known tag's 4x2 predicted corners, px, from one camera pose.

    One vectorized projection for every known tag of the frame.
    """
    ids = [o.tag_id for o in observations if o.tag_id in corners_map]
    if not ids:
        return {}
    points_map = np.concatenate([corners_map[i] for i in ids])
    R_map_cam = np.asarray(T_map_cam.rotation().matrix())
    # p_cam = R_map_cam^T (p_map - t_map_cam)
    points_cam = (points_map - np.asarray(T_map_cam.translation())) @ R_map_cam
    pixels = camera.project(points_cam)
    return {tag_id: pixels[4 * i: 4 * i + 4] for i, tag_id in enumerate(ids)}


def corner_rms_px(predicted_px: FloatArray, measured_px: FloatArray) -> float:
    """Return the RMS distance of measured corners from predicted ones, px (inf if none)."""
    residual = predicted_px - measured_px
    # One reduction instead of isfinite/sum/mean: a NaN or inf corner makes it non-finite.
    squared = float(np.vdot(residual, residual))
    return math.sqrt(squared / len(residual)) if math.isfinite(squared) else math.inf


class CornerLandmarks:
    """Adds a tag's corner projection factors on landmarks pinned at the survey.

    Args:
        config: layout, noise, `lag_s` and `corner_landmark_window_s`.
        camera: the corner-factor lens model.
        T_base_cam: camera optical frame in base_link (body_P_sensor).
    """

    def __init__(self, config: EstimatorConfig, camera: CornerCamera,
                 T_base_cam: Pose3) -> None:
        self._config = config
        self._camera = camera
        self._T_base_cam = T_base_cam
        self._noise = corner_noise(config.corner_sigma_px, config.robust_kernel,
                                   config.robust_k)
        self._landmark_noise = gtsam.noiseModel.Isotropic.Sigma(3, _LANDMARK_SIGMA_M)
        self._factor_type = corner_factor_type(camera.calibration)
        self.corners_map = {spec.tag_id: spec.corners_map() for spec in config.layout}
        self._last_seen_s: dict[int, float] = {}
        self._pruned_s = -math.inf

    def add(self, k: int, t_s: float, prev_t_s: float, observation: TagObservation,
            graph: Any, values: Any, stamps: dict[int, float], noise: Any = None,
            shift_sigma_m: float | None = None) -> None:
        """Add the tag's four projection factors (and landmarks no longer in the window).

        Args:
            k: keyframe index (key X(k)).
            t_s: this keyframe's time, s.
            prev_t_s: the previous keyframe's time (the smoother's last update), s.
            observation: a tag in the layout (its corners measured or synthesized).
            graph, values, stamps: the frame's new factors, values and key times.
            noise: the corners' pixel noise model (None: `corner_sigma_px`'s).
            shift_sigma_m: the four corners may move together by this much (a detector
                whose pose noise shifts the whole tag), rigidly tied to each other;
                None pins each at the survey. Per-frame landmarks only.
        """
        self._forget_dropped(prev_t_s)
        corners_map = self.corners_map[observation.tag_id]
        measured_px = self._camera.measurement_px(observation.corners_px)
        pose_key = X(k)
        noise = self._noise if noise is None else noise
        shift_noise = None if shift_sigma_m is None else \
            gtsam.noiseModel.Isotropic.Sigma(3, shift_sigma_m)
        # Values.insert dispatches on the type in Python; insertPoint3 does not.
        insert = values.insertPoint3
        stamp_s = t_s if shift_noise is not None else self._stamp_s(t_s)
        keys = [self._key(k, observation.tag_id, c) for c in range(4)]
        for c, key in enumerate(keys):
            if shift_noise is not None and c > 0:
                # marginalising the common shift s ~ N(0, s^2 I): corners' noise s^2 11^T
                insert(key, corners_map[c])
                graph.add(gtsam.BetweenFactorPoint3(
                    keys[0], key, corners_map[c] - corners_map[0], self._landmark_noise))
            elif shift_noise is not None:
                insert(key, corners_map[c])
                graph.add(gtsam.PriorFactorPoint3(key, corners_map[c], shift_noise))
            elif not self._alive(key, prev_t_s):
                insert(key, corners_map[c])
                graph.add(gtsam.PriorFactorPoint3(key, corners_map[c], self._landmark_noise))
            self._last_seen_s[key] = t_s
            stamps[key] = stamp_s
            # corner_projection_factor's factor, its class chosen once (per-frame cost)
            graph.add(self._factor_type(measured_px[c], noise, pose_key, key,
                                        self._camera.calibration, False, False,
                                        self._T_base_cam))

    def _stamp_s(self, t_s: float) -> float:
        # The smoother marginalizes keys older than (latest - lag): a per-frame pinned
        # landmark stamped (window - lag) earlier leaves `corner_landmark_window_s` after
        # its frame (never in the update that adds it: + 1 us).
        window_s = self._config.corner_landmark_window_s
        if window_s is None or window_s >= self._config.lag_s:
            return t_s
        return t_s - self._config.lag_s + window_s + 1e-6

    def _forget_dropped(self, prev_t_s: float) -> None:
        # Per-frame keys are never seen again once the smoother dropped them: forget
        # them once a lag, so the bookkeeping is a window too, not one entry per corner
        # ever seen.
        if prev_t_s - self._pruned_s < self._config.lag_s:
            return
        self._pruned_s = prev_t_s
        self._last_seen_s = {key: last for key, last in self._last_seen_s.items()
                             if self._alive(key, prev_t_s)}

    def __len__(self) -> int:
        return len(self._last_seen_s)

    def reset(self) -> None:
        """Forget which landmarks are in the window (the smoother was restarted)."""
        self._last_seen_s.clear()

    def _key(self, k: int, tag_id: int, corner: int) -> int:
        # Per-frame keys are leaves eliminated at once, pinned by a tight prior. (Keys
        # shared by the window's frames were an option until 2026-12-18: a denser Bayes
        # tree, and keys the smoother's marginalization could not remove.)
        return int(L(k * _MAX_TAG_CORNERS + tag_id * 4 + corner))

    def _alive(self, key: int, prev_t_s: float) -> bool:
        # The smoother drops keys whose timestamp fell behind (latest - lag) at the last
        # update; a landmark seen since then is still in the window.
        last = self._last_seen_s.get(key)
        return last is not None and last >= prev_t_s - self._config.lag_s + 1e-6
