"""Read the tagslam_test recordings: TagSLAM's tagslam.yaml (fixed tags), camera_poses.yaml
(T_rig_cam), the detections bag and TagSLAM's reference trajectory."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gtsam
import numpy as np

from slam.trajectory import Trajectory
from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tags.layout import TagLayout, TagSpec
from tags.types import Pose3, TagObservation
from tags.yamlio import load_yaml
from tools.replay.tagslam import pose_from_tagslam

__all__ = ["TagslamRecording", "camera_only_fg", "errors_vs_reference", "load_recording",
           "pose_from_tagslam"]


@dataclass(frozen=True)
class TagslamRecording:
    """One tagslam_test example.

    Attributes:
        layout: the fixed tags, T_world_tag (body pose composed with the tag pose).
        default_size_m: tag size for tags not listed.
        camera: the lens.
        T_rig_cam: camera in the rig body (base_link here).
        frames: (stamp_ns, observations) of every frame; observations for all tags.
        reference: TagSLAM's rig trajectory in world.
    """

    layout: TagLayout
    default_size_m: float
    camera: CameraModel
    T_rig_cam: Pose3
    frames: list[tuple[int, list[TagObservation]]]
    reference: Trajectory


def load_recording(folder: str | Path, corner_offset_px: float = 0.5) -> TagslamRecording:
    """Load a tagslam_test example folder (test_16, ...)."""
    from tags.pose import observe_tag
    from tools.bags import BagSource, TopicKind

    folder = Path(folder)
    config = load_yaml(folder / "tagslam.yaml")
    specs: dict[int, TagSpec] = {}
    default_size = 0.16
    for body in config["bodies"]:
        for _, item in body.items():
            default_size = float(item.get("default_tag_size", default_size))
            T_world_body = pose_from_tagslam(item["pose"]) if "pose" in item else gtsam.Pose3()
            for tag in item.get("tags", []) or []:
                size = float(tag.get("size", default_size))
                specs[int(tag["id"])] = TagSpec(int(tag["id"]), size,
                                                T_world_body.compose(pose_from_tagslam(tag["pose"])))
    layout = TagLayout("tag36h11", specs)
    camera = CameraModel(load_camera_info(folder / "cameras.yaml"))
    T_rig_cam = pose_from_tagslam(load_yaml(folder / "camera_poses.yaml")["cam0"]["pose"])
    frames: list[tuple[int, list[TagObservation]]] = []
    for item in BagSource(folder / "tag_detections.bag", kinds=(TopicKind.TAGS,),
                          apriltag_corner_offset_px=corner_offset_px).records():
        observations = []
        for det in item.record.corners:  # type: ignore[union-attr]
            size = specs[det.tag_id].size_m if det.tag_id in specs else default_size
            obs = observe_tag(item.stamp_ns, det.tag_id, det.corners_px, size, camera)
            if obs is not None:
                observations.append(obs)
        frames.append((item.stamp_ns, observations))
    stamps, poses = [], []
    for item in BagSource(folder / "reference.bag", kinds=(TopicKind.ESTIMATE,)).records():
        stamps.append(item.stamp_ns)
        poses.append(item.record.T_map_base)  # type: ignore[union-attr]
    return TagslamRecording(layout, default_size, camera, T_rig_cam, frames,
                            Trajectory.from_poses(stamps, poses))


def camera_only_fg(recording: TagslamRecording, layout: TagLayout, mode: Any) -> Any:
    """Run camera-only fg (no IMU, no water prior) over a recording; return the estimator.

    Args:
        recording: the tagslam_test example.
        layout: the tag layout to localise against (usually the surveyed one).
        mode: `slam.Mode` (online or smoother).
    """
    from slam import EstimatorConfig, Platform, make_estimator
    from tags.rig import ImuNoise, RigConfig

    rig = RigConfig(recording.T_rig_cam, gtsam.Pose3(), ImuNoise())
    config = EstimatorConfig(layout=layout, camera=recording.camera, rig=rig,
                             use_imu=False, platform=Platform.FREE, mode=mode)
    estimator = make_estimator("fg", config)
    for stamp_ns, observations in recording.frames:
        estimator.add_tags(stamp_ns, observations)
    return estimator


def errors_vs_reference(trajectory: Trajectory, reference: Trajectory) -> np.ndarray:
    """Return position errors (m) at the stamps the reference has exactly (no alignment)."""
    ref = {int(s): reference.pose(i) for i, s in enumerate(reference.stamps_ns)}
    return np.array([np.linalg.norm(trajectory.pose(i).translation() - ref[int(s)].translation())
                     for i, s in enumerate(trajectory.stamps_ns) if int(s) in ref])
