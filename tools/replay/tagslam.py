"""Turn a TagSLAM example folder into the files `berth replay` reads (`berth import tagslam`).

A folder (berndpfrommer/tagslam_test layout) holds tagslam.yaml (bodies: static ones with
a pose, tags with poses or a board), camera_poses.yaml (T_rig_cam), cameras.yaml
(Kalibr camchain) and reference.bag (TagSLAM's own estimate of each moving body).

Two rigs occur:
- a moving camera rig among static tags: map is TagSLAM's world, base_link the rig;
  tags of non-static bodies without poses are left for `berth map` to survey;
- a static camera watching a moving board: map is the board's frame (its tags are all
  known from the board layout), base_link the static rig, so berth estimates the rig in
  the board frame; the reference becomes T_board_rig = T_world_board^-1 T_world_rig.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gtsam
import numpy as np

from slam.trajectory import Trajectory, write_tum
from tags.camera_yaml import load_camera_info, save_camera_info
from tags.layout import TagLayout, TagSpec, layout_to_yaml
from tags.rig import ImuNoise, pose_to_yaml
from tags.types import Pose3
from tags.yamlio import dump_yaml, load_yaml
from tools.bags import BagSource, TopicKind
from tools.errors import ToolError

__all__ = ["TagslamImport", "import_tagslam", "pose_from_tagslam"]


def pose_from_tagslam(node: Mapping[str, Any]) -> Pose3:
    """Return a TagSLAM pose ({position: {x,y,z}, rotation: {x,y,z}}, axis-angle rad)."""
    p = node["position"]
    r = node["rotation"]
    rotation = gtsam.Rot3.Expmap(np.array([float(r["x"]), float(r["y"]), float(r["z"])]))
    return gtsam.Pose3(rotation, np.array([float(p["x"]), float(p["y"]), float(p["z"])]))


@dataclass(frozen=True)
class TagslamImport:
    """What `import_tagslam` wrote and how to use it.

    Attributes:
        out_dir: the folder with world.yaml, camera.yaml, boat.yaml, truth.tum.
        frame: `world` (moving rig) or `board:NAME` (static rig, moving board).
        known_tags: ids whose poses world.yaml gives (anchors for `berth map`).
        survey_needed: True when the detections hold tags of unknown pose.
        reference_poses: poses written to truth.tum.
    """

    out_dir: Path
    frame: str
    known_tags: tuple[int, ...]
    survey_needed: bool
    reference_poses: int

    def as_dict(self) -> dict[str, Any]:
        """Return a JSON-ready summary."""
        return {"out": str(self.out_dir), "frame": self.frame,
                "known_tags": list(self.known_tags), "survey_needed": self.survey_needed,
                "reference_poses": self.reference_poses}


@dataclass(frozen=True)
class _Body:
    name: str
    is_static: bool
    T_world_body: Pose3 | None
    tags: dict[int, TagSpec]  # T_body_tag


def _body_tags(item: Mapping[str, Any]) -> dict[int, TagSpec]:
    default_size = float(item.get("default_tag_size", 0.0) or 0.0)
    tags: dict[int, TagSpec] = {}
    for tag in item.get("tags", []) or []:
        if "pose" not in tag:
            continue
        size = float(tag.get("size", default_size))
        tags[int(tag["id"])] = TagSpec(int(tag["id"]), size, pose_from_tagslam(tag["pose"]))
    board = item.get("board")
    if board is not None:
        # TagSLAM's board: tag (row, col) centred at (col, row) * size * (1 + spacing) in
        # the board frame, then moved by the inverse of the board's `pose`.
        size = float(board["tag_size"])
        pitch = size * (1.0 + float(board["tag_spacing"]))
        T_body_board = pose_from_tagslam(board["pose"]).inverse() if "pose" in board \
            else gtsam.Pose3()
        tag_id = int(board["tag_start_id"])
        for row in range(int(board["tag_rows"])):
            for col in range(int(board["tag_columns"])):
                centre = gtsam.Pose3(gtsam.Rot3(), np.array([col * pitch, row * pitch, 0.0]))
                tags[tag_id] = TagSpec(tag_id, size, T_body_board.compose(centre))
                tag_id += 1
    return tags


def _bodies(config: Mapping[str, Any], path: Path) -> dict[str, _Body]:
    bodies: dict[str, _Body] = {}
    try:
        for entry in config["bodies"]:
            for name, item in entry.items():
                bodies[str(name)] = _Body(
                    str(name), bool(item.get("is_static", False)),
                    pose_from_tagslam(item["pose"]) if "pose" in item else None,
                    _body_tags(item))
    except (KeyError, TypeError, ValueError) as exc:
        raise ToolError(f"{path}: not a TagSLAM config ({exc!r})") from exc
    return bodies


def _reference(bag: Path, body: str) -> Trajectory:
    topic = f"/tagslam/odom/body_{body}"
    source = BagSource(bag, topics={TopicKind.TRUTH: topic}, kinds=(TopicKind.TRUTH,))
    stamps, poses = [], []
    for item in source.records():
        stamps.append(item.stamp_ns)
        poses.append(item.record.T_map_base)  # type: ignore[union-attr]
    if not stamps:
        raise ToolError(f"{bag}: no poses on {topic}")
    return Trajectory.from_poses(stamps, poses)


def import_tagslam(folder: Path, out_dir: Path, camera: str = "cam0") -> TagslamImport:
    """Write world.yaml, camera.yaml, boat.yaml and truth.tum for a TagSLAM example.

    Args:
        folder: the example (tagslam.yaml, camera_poses.yaml, cameras.yaml, reference.bag).
        out_dir: where to write (created).
        camera: the camera of cameras.yaml to use.

    Returns:
        What was written (see `TagslamImport`).

    Raises:
        ToolError, ConfigError, BagError: missing or malformed inputs.
    """
    config = load_yaml(folder / "tagslam.yaml")
    bodies = _bodies(config, folder / "tagslam.yaml")
    cameras = load_yaml(folder / "cameras.yaml")
    rig_name = str(cameras.get(camera, {}).get("rig_body", ""))
    if rig_name not in bodies:
        raise ToolError(f"{folder / 'cameras.yaml'}: {camera}.rig_body {rig_name!r} is not a "
                        f"body of tagslam.yaml ({', '.join(bodies)})")
    rig = bodies[rig_name]
    T_rig_cam = pose_from_tagslam(load_yaml(folder / "camera_poses.yaml")[camera]["pose"])
    moving_boards = [b for b in bodies.values()
                     if not b.is_static and b.name != rig_name and b.tags]
    reference_bag = folder / "reference.bag"
    if rig.is_static and moving_boards:
        # Static camera, moving board: the board's frame is map.
        board = moving_boards[0]
        if rig.T_world_body is None:
            raise ToolError(f"{folder / 'tagslam.yaml'}: static rig {rig_name!r} has no pose")
        layout = TagLayout("tag36h11", dict(board.tags))
        world_board = _reference(reference_bag, board.name)
        T_world_rig = rig.T_world_body
        reference = Trajectory.from_poses(
            world_board.stamps_ns,
            [world_board.pose(i).inverse().compose(T_world_rig)
             for i in range(len(world_board))])
        frame, survey_needed = f"board:{board.name}", False
    else:
        specs: dict[int, TagSpec] = {}
        for body in bodies.values():
            if body.is_static and body.T_world_body is not None:
                for spec in body.tags.values():
                    specs[spec.tag_id] = TagSpec(spec.tag_id, spec.size_m,
                                                 body.T_world_body.compose(spec.T_map_tag))
        if not specs:
            raise ToolError(f"{folder / 'tagslam.yaml'}: no static tag with a known pose")
        layout = TagLayout("tag36h11", specs)
        reference = _reference(reference_bag, rig_name)
        frame, survey_needed = "world", True
    out_dir.mkdir(parents=True, exist_ok=True)
    dump_yaml(out_dir / "world.yaml", layout_to_yaml(layout))
    save_camera_info(out_dir / "camera.yaml", load_camera_info(folder / "cameras.yaml", camera))
    noise = ImuNoise()
    dump_yaml(out_dir / "boat.yaml", {
        "name": f"TagSLAM rig {rig_name} ({folder.name})",
        "T_base_cam": pose_to_yaml(T_rig_cam),
        "T_base_imu": pose_to_yaml(gtsam.Pose3()),
        "imu": {"gyro_noise_density": noise.gyro_noise_density,
                "accel_noise_density": noise.accel_noise_density,
                "gyro_random_walk": noise.gyro_random_walk,
                "accel_random_walk": noise.accel_random_walk},
    })
    write_tum(out_dir / "truth.tum", reference,
              header=f"TagSLAM's estimate from {reference_bag} ({frame}), not measured truth")
    return TagslamImport(out_dir, frame, tuple(sorted(layout.tags)), survey_needed,
                         len(reference))
