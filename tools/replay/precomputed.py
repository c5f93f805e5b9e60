"""Turn detections carried in a bag into TagObservations the estimator takes.

Two kinds exist in the wild:
- apriltag_msgs/ApriltagArrayStamped (apriltag_ros, the MIT detector TagSLAM uses):
  corners in the detector's own order — counter-clockwise in the image starting at the
  tag's bottom-left (BL, BR, TR, TL) — and, for AprilRobotics-based detectors, pixel
  centres at +0.5 px. We reorder to berth's official order (TL, TR, BR, BL) and shift by
  `corner_offset_px`, then solve both IPPE branches exactly as for our own detections.
- ar_track_alvar_msgs/AlvarMarkers: one pose per marker, no corners, possibly already the
  flipped branch. The observation gets that single solution and corners synthesized by
  projecting it, marked `corners_measured=False` so no estimator treats them as pixels.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from tags.camera import CameraModel
from tags.frames import tag_corners_in_tag_frame
from tags.layout import TagLayout
from tags.pose import observe_tag, reprojection_rms_px
from tags.types import TagDetections, TagObservation, TagPoseSolution

__all__ = ["APRILTAG_MSG_TO_OFFICIAL", "observations_from_detections"]

APRILTAG_MSG_TO_OFFICIAL = (3, 2, 1, 0)
"""Index into apriltag_msgs corners for official TL, TR, BR, BL (checked on tagslam_test)."""


def observations_from_detections(
    detections: TagDetections, layout: TagLayout, camera: CameraModel,
    corner_offset_px: float, stats: Counter[str],
) -> list[TagObservation]:
    """Convert one frame of bag detections into observations of tags in the layout.

    Args:
        detections: corners (apriltag_msgs) and/or poses (ar_track_alvar) of one frame.
        layout: the known tags (unknown ids are counted in `stats` and skipped).
        camera: the lens the detections were made with.
        corner_offset_px: subtracted from apriltag_msgs corners (0.5 for AprilRobotics).
        stats: counters updated in place (`unknown_tag`, `ippe_failed`).

    Returns:
        Observations, both IPPE branches for corner detections.
    """
    out: list[TagObservation] = []
    for corner_det in detections.corners:
        spec = layout.get(corner_det.tag_id)
        if spec is None:
            stats["unknown_tag"] += 1
            continue
        corners = corner_det.corners_px[list(APRILTAG_MSG_TO_OFFICIAL)] - corner_offset_px
        obs = observe_tag(detections.stamp_ns, corner_det.tag_id, corners, spec.size_m, camera,
                          corner_det.decision_margin, corner_det.hamming)
        if obs is None:
            stats["ippe_failed"] += 1
            continue
        out.append(obs)
    for pose_det in detections.poses:
        spec = layout.get(pose_det.tag_id)
        if spec is None:
            stats["unknown_tag"] += 1
            continue
        local = tag_corners_in_tag_frame(spec.size_m)
        pts_cam = np.array([pose_det.T_cam_tag.transformFrom(p) for p in local])
        corners = camera.project(pts_cam)
        if not np.all(np.isfinite(corners)):
            stats["pose_behind_camera"] += 1
            continue
        solution = TagPoseSolution(pose_det.T_cam_tag,
                                   reprojection_rms_px(camera, pose_det.T_cam_tag, local, corners))
        out.append(TagObservation(detections.stamp_ns, pose_det.tag_id, corners, spec.size_m,
                                  (solution,), corners_measured=False))
    return out
