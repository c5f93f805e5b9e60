"""ar_track_alvar flips that no formula makes: iterative PnP on noisy projected corners.

`tools.sim.alvar`'s mirror source reports, inside drawn regions, the mirrored IPPE branch:
the exact relation the estimator's mirror hypothesis inverts, so it cannot show whether
the estimator copes with flips it was not built around. This source makes the reports the
way ar_track_alvar did: alvar's `Camera::CalcExteriorOrientation` hands the marker's
corners to OpenCV's `cvFindExtrinsicCameraParams2`, i.e. `cv2.solvePnP(...,
SOLVEPNP_ITERATIVE)` with no extrinsic guess (a homography start for planar points, DLT
for non-planar ones, then Levenberg-Marquardt). We project the true corners through the
lens, add pixel noise, rectify (alvar ran on the rectified image) and solve; whatever
minimum the optimiser lands in is reported. Flips, when they happen, come from the noise
and the solver, not from a chosen branch.

Corner noise (`PnpCornerNoise`, std per axis, px), three independent parts added in
quadrature:

- size: alvar fits lines to the marker's edges and intersects them; with a fixed edge
  width in pixels the corner error grows as the marker shrinks: `size_std_px` at
  `ref_side_px` (0.3 px at a 100 px side), scaled by ref / side (3 px at 10 px);
- obliquity: foreshortened edges are blurred across more pixels; the size term is
  multiplied by 1 / sqrt(cos(view angle)) (1.4x at 60 deg);
- motion blur: the yaw rate smears the image horizontally by |r| x exposure x fx px
  (the renderer's model, 12 ms shutter); where the threshold cuts that smear moves each
  corner along x by up to the smear: `blur_fraction` (0.3 ~ 1/sqrt(12), a box's std) of
  its length, on x only;
- a floor `floor_std_px` (0.1 px: quantisation, JPEG).

So a 150 px frontal near tag gets ~0.2 px and a 15 px tag seen at 60 deg from a turning
boat 2-3 px: ar_track_alvar's own behaviour (a few tenths of a pixel near, pixels far).

Two modes, as for the mirror source: per tag (one PnP per marker, 4 corners) and bundle
(one PnP over every visible marker's corners in map coordinates, every tag then reported
from that one camera: ar_track_alvar's MultiMarker). A report is *wrong* when the camera it
implies is more than `WRONG_CAMERA_M` from the truth or its rotation more than
`WRONG_ROTATION_DEG` off; every wrong report is a row of flips.csv, with a kind: "mirror"
(rotation off by more than `WRONG_ROTATION_DEG` and nearer the noise-free mirrored IPPE
branch than the truth: a flip), "rotation" (off by as much, but not towards the mirrored
branch) or "noise" (rotation within `WRONG_ROTATION_DEG` but the implied camera more than
`WRONG_CAMERA_M` off: at 2 m a 3 deg tilt error of a small tag moves it 0.1 m).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from planning.world import WorldConfig
from tags.camera import CameraModel
from tags.frames import tag_corners_in_tag_frame
from tags.layout import TagSpec
from tags.pose import pose_from_rvec_tvec
from tags.types import FloatArray, Pose3, TagPoseDetection
from tools.sim.alvar import (
    AlvarMode,
    AlvarNoise,
    AlvarReport,
    FlipEvent,
    mirrored_pose,
    visible_tags,
)

__all__ = ["WRONG_CAMERA_M", "WRONG_ROTATION_DEG", "PnpCornerNoise", "simulate_alvar_pnp"]

WRONG_CAMERA_M = 0.1
"""A report whose implied camera is farther than this from the truth is wrong, m (the
bundle-jump threshold of the mirror source: beyond the 0.5-3 cm of honest noise)."""

WRONG_ROTATION_DEG = 10.0
"""...or whose rotation is off by more than this, deg."""


@dataclass(frozen=True)
class PnpCornerNoise:
    """Pixel noise of the corners alvar's edge fitting finds (std per axis, px).

    Attributes:
        floor_std_px: noise of a large, frontal, still marker, px.
        size_std_px: size term at `ref_side_px`, px; scales as ref / side.
        ref_side_px: the side length the size term is quoted at, px.
        exposure_time_s: shutter time, s (the renderer's 12 ms).
        blur_fraction: x noise as a fraction of the motion-blur length.
    """

    floor_std_px: float = 0.1
    size_std_px: float = 0.15
    ref_side_px: float = 100.0
    exposure_time_s: float = 0.012
    blur_fraction: float = 0.3

    def std_px(self, side_px: float, view_angle_rad: float, blur_px: float
               ) -> tuple[float, float]:
        """Return the corner noise (x std, y std) px of one marker.

        Args:
            side_px: the marker's shortest projected side, px.
            view_angle_rad: angle between the marker normal and the ray to it, rad.
            blur_px: horizontal motion-blur length, px.
        """
        size = (self.size_std_px * self.ref_side_px / max(side_px, 1.0)
                / math.sqrt(max(math.cos(view_angle_rad), 0.05)))
        y_std = math.hypot(self.floor_std_px, size)
        return math.hypot(y_std, self.blur_fraction * blur_px), y_std


def _rotation_deg(R_a: FloatArray, R_b: FloatArray) -> float:
    cos = (float(np.trace(np.asarray(R_a).T @ np.asarray(R_b))) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, cos))))


def _noisy_corners(T_cam_tag: Pose3, spec: TagSpec, camera: CameraModel, blur_px: float,
                   noise: PnpCornerNoise, rng: np.random.Generator
                   ) -> tuple[FloatArray, float]:
    """Return (4x2 rectified noisy pixels, the x std used px) of one visible marker."""
    local = tag_corners_in_tag_frame(spec.size_m)
    pixels = camera.project(np.array([T_cam_tag.transformFrom(p) for p in local]))
    t = np.asarray(T_cam_tag.translation())
    normal = np.asarray(T_cam_tag.rotation().matrix())[:, 2]
    view = math.acos(min(1.0, max(-1.0, float(normal @ (-t / np.linalg.norm(t))))))
    side = float(np.linalg.norm(pixels - np.roll(pixels, 1, axis=0), axis=1).min())
    x_std, y_std = noise.std_px(side, view, blur_px)
    noisy = pixels + rng.normal(0.0, 1.0, (4, 2)) * np.array([x_std, y_std])
    # alvar ran on the rectified image: undistort, then back to pixels through K.
    normalized = camera.undistort_points(noisy).reshape(-1, 2)
    K = camera.K
    rect = normalized * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])
    return rect, x_std


def _solve_iterative(points_obj: FloatArray, rect_px: FloatArray, K: FloatArray
                     ) -> Pose3 | None:
    """Return T_cam_obj from OpenCV's iterative PnP with no guess, or None if it fails."""
    try:
        ok, rvec, tvec = cv2.solvePnP(points_obj.reshape(-1, 1, 3),
                                      rect_px.reshape(-1, 1, 2), K, None,
                                      flags=cv2.SOLVEPNP_ITERATIVE)
    except cv2.error:
        return None
    if not ok or not np.all(np.isfinite(rvec)) or not np.all(np.isfinite(tvec)):
        return None
    return pose_from_rvec_tvec(rvec, tvec)


def _kind(reported: Pose3, T_cam_tag: Pose3, spec: TagSpec, camera: CameraModel,
          angle_deg: float) -> str:
    """Classify a wrong report: 'mirror', 'rotation' or 'noise' (see the module doc)."""
    if angle_deg <= WRONG_ROTATION_DEG:
        return "noise"
    mirrored = mirrored_pose(T_cam_tag, spec, camera)
    R = reported.rotation().matrix()
    if mirrored is not None and _rotation_deg(R, mirrored.rotation().matrix()) < angle_deg:
        return "mirror"
    return "rotation"


def simulate_alvar_pnp(stamps_ns: Sequence[int], T_map_cams: Sequence[Pose3],
                       yaw_rates_radps: Sequence[float], world: WorldConfig,
                       camera: CameraModel, noise: AlvarNoise, rng: np.random.Generator,
                       mode: AlvarMode = AlvarMode.INDEPENDENT,
                       corner_noise: PnpCornerNoise | None = None,
                       ) -> tuple[list[AlvarReport], list[FlipEvent]]:
    """Emulate ar_track_alvar's /ar_pose_marker by iterative PnP on noisy corners.

    Args:
        stamps_ns: message stamps, ns.
        T_map_cams: true camera optical frame in map at each stamp.
        yaw_rates_radps: boat yaw rate at each stamp (sets the motion blur), rad/s.
        world: tags and layout.
        camera: the lens (and resolution) the detector ran on.
        noise: detectability (range, size, view angle); its pose stds are not used.
        rng: the alvar generator.
        mode: one PnP per marker, or one over all visible markers (bundle).
        corner_noise: the pixel noise model (default `PnpCornerNoise()`).

    Returns:
        (one report per stamp, one FlipEvent per wrong (stamp, tag) report: region -1,
        branch_angle_deg the rotation error from the truth, kind and corner_std_px set).
    """
    pixel_noise = corner_noise or PnpCornerNoise()
    K = camera.K
    focal_px = float(K[0, 0])
    reports: list[AlvarReport] = []
    events: list[FlipEvent] = []
    for stamp, T_map_cam, yaw_rate in zip(stamps_ns, T_map_cams, yaw_rates_radps):
        seen = visible_tags(T_map_cam, world, camera, noise)
        blur_px = abs(float(yaw_rate)) * pixel_noise.exposure_time_s * focal_px
        measured = [(spec, T_cam_tag, *_noisy_corners(T_cam_tag, spec, camera, blur_px,
                                                      pixel_noise, rng))
                    for spec, T_cam_tag in seen]
        detections: list[TagPoseDetection] = []
        if mode is AlvarMode.BUNDLE and measured:
            obj = np.concatenate([np.array([spec.T_map_tag.transformFrom(p) for p in
                                            tag_corners_in_tag_frame(spec.size_m)])
                                  for spec, *_ in measured])
            rect = np.concatenate([m[2] for m in measured])
            T_cam_map = _solve_iterative(obj, rect, K)
            if T_cam_map is not None:
                x_std = max(m[3] for m in measured)
                for spec, T_cam_tag, _, _ in measured:
                    reported = T_cam_map.compose(spec.T_map_tag)
                    if float(reported.translation()[2]) <= 0.05:
                        continue
                    detections.append(TagPoseDetection(spec.tag_id, reported, 0.0))
                    _record(events, int(stamp), spec, T_cam_tag, reported, T_map_cam,
                            camera, x_std)
        else:
            for spec, T_cam_tag, rect, x_std in measured:
                reported_tag = _solve_iterative(tag_corners_in_tag_frame(spec.size_m), rect, K)
                if reported_tag is None or float(reported_tag.translation()[2]) <= 0.05:
                    continue
                detections.append(TagPoseDetection(spec.tag_id, reported_tag, 0.0))
                _record(events, int(stamp), spec, T_cam_tag, reported_tag, T_map_cam, camera,
                        x_std)
        reports.append(AlvarReport(int(stamp), tuple(detections)))
    return reports, events


def _record(events: list[FlipEvent], stamp_ns: int, spec: TagSpec, T_cam_tag: Pose3,
            reported: Pose3, T_map_cam: Pose3, camera: CameraModel, x_std_px: float) -> None:
    """Append a FlipEvent if the report is wrong (see WRONG_CAMERA_M, WRONG_ROTATION_DEG)."""
    implied = spec.T_map_tag.compose(reported.inverse())
    error_m = float(np.linalg.norm(np.asarray(implied.translation())
                                   - np.asarray(T_map_cam.translation())))
    angle = _rotation_deg(T_cam_tag.rotation().matrix(), reported.rotation().matrix())
    if error_m <= WRONG_CAMERA_M and angle <= WRONG_ROTATION_DEG:
        return
    events.append(FlipEvent(stamp_ns, spec.tag_id, -1,
                            float(np.linalg.norm(T_cam_tag.translation())), angle, error_m,
                            kind=_kind(reported, T_cam_tag, spec, camera, angle),
                            corner_std_px=x_std_px))

