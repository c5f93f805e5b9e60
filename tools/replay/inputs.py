"""Find the files a recording is replayed with: beside the bag, else datasets/pool.

`berth sim` writes world.yaml, camera.yaml and boat.yaml beside its bag, so a bag and
its inputs travel together; an explicit flag always wins, and datasets/pool is the
fallback for bags recorded elsewhere.
"""

from __future__ import annotations

from pathlib import Path

from planning.world import default_dataset_dir
from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tools.bags import BagSource, TopicKind

__all__ = ["camera_for_bag", "input_file"]


def input_file(explicit: Path | None, bag: Path, name: str) -> Path:
    """Return `explicit`, else `name` beside the bag if it exists, else datasets/pool/name."""
    if explicit is not None:
        return explicit
    beside = (bag if bag.is_dir() else bag.parent) / name
    return beside if beside.exists() else default_dataset_dir() / name


def camera_for_bag(source: BagSource, bag: Path,
                   explicit: Path | None = None) -> tuple[CameraModel, str]:
    """Return the camera model and where it came from.

    Order: the explicit file, the bag's CameraInfo, camera.yaml beside the bag, then
    datasets/pool/camera.yaml.

    Raises:
        ConfigError: if the chosen camera file is missing or malformed.
    """
    if explicit is not None:
        return CameraModel(load_camera_info(explicit)), str(explicit)
    info = source.first_camera_info()
    if info is not None:
        return CameraModel(info), f"{bag}:{source.topic(TopicKind.CAMERA_INFO)}"
    path = input_file(None, bag, "camera.yaml")
    return CameraModel(load_camera_info(path)), str(path)
