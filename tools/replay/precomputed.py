"""Turn detections carried in a bag into TagObservations the estimator takes.

Two kinds exist in the wild:
- apriltag_msgs/ApriltagArrayStamped (apriltag_ros, the MIT detector TagSLAM uses):
  corners that the bag reader has already put in berth's convention (official order,
  OpenCV pixels; `tools.bags.convert.official_corners_from_apriltag_msg`). We solve
  both IPPE branches exactly as for our own detections.
- ar_track_alvar_msgs/AlvarMarkers: one pose per marker, no corners, possibly already the
  flipped branch. The observation gets that single solution and corners synthesized by
  projecting it, marked `corners_measured=False` so no estimator treats them as pixels.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from tags.camera import CameraModel
from tags.layout import TagLayout
from tags.pose import observe_tag, project_tag_corners
from tags.types import TagDetections, TagObservation, TagPoseSolution

__all__ = ["observations_from_detections"]


def observations_from_detections(
    detections: TagDetections, layout: TagLayout, camera: CameraModel, stats: Counter[str],
) -> list[TagObservation]:
    """Convert one frame of bag detections into observations of tags in the layout.

    Args:
        detections: corners (apriltag_msgs, berth's convention) and/or poses
            (ar_track_alvar) of one frame.
        layout: the known tags (unknown ids are counted in `stats` and skipped).
        camera: the lens the detections were made with.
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
        obs = observe_tag(detections.stamp_ns, corner_det.tag_id, corner_det.corners_px,
                          spec.size_m, camera, corner_det.decision_margin, corner_det.hamming)
        if obs is None:
            stats["ippe_failed"] += 1
            continue
        out.append(obs)
    for pose_det in detections.poses:
        spec = layout.get(pose_det.tag_id)
        if spec is None:
            stats["unknown_tag"] += 1
            continue
        corners = project_tag_corners(camera, pose_det.T_cam_tag, spec.size_m)
        if not np.all(np.isfinite(corners)):
            stats["pose_behind_camera"] += 1
            continue
        # The corners are this pose's own projection: its reprojection error is zero.
        solution = TagPoseSolution(pose_det.T_cam_tag, 0.0)
        out.append(TagObservation(detections.stamp_ns, pose_det.tag_id, corners, spec.size_m,
                                  (solution,), corners_measured=False))
    return out
