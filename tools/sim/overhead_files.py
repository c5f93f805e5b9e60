"""The overhead video's files: the mp4 with its per-frame truth CSV, and the camera YAML.

overhead.csv holds per frame the drone's pose, the water plane's homography and whether
both markers are in view; overhead_camera.yaml the drone camera's intrinsics (ROS
camera_info) with its rolling-shutter readout (`rolling_shutter_readout_s`, s), and the
run's boat.yaml gets the deck height the markers were drawn at (`overhead_markers.height`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2

from planning.world import load_world
from tags.camera_yaml import camera_info_to_yaml
from tags.types import Image
from tags.yamlio import atomic_write_text, dump_yaml, load_yaml
from tools.errors import ToolError
from tools.groundtruth.config import READOUT_KEY
from tools.sim.overhead import DroneView, OverheadSettings, dock_roof_m, overhead_camera_info

__all__ = ["write_overhead_sidecars", "write_overhead_video"]


def write_overhead_sidecars(camera_path: Path, boat_path: Path | None,
                            settings: OverheadSettings, world_path: Path | None = None
                            ) -> None:
    """Write the drone camera's YAML, the marker height into the run's boat.yaml, the roof.

    Args:
        camera_path: overhead_camera.yaml to write.
        boat_path: the run's copy of boat.yaml (rewritten if the markers sit above the
            water; None: left alone).
        settings: the overhead camera.
        world_path: the run's copy of world.yaml (given the roof as
            `overhead_occluders` if it was drawn, as a lab lists its dock's roof; None:
            left alone).
    """
    data = camera_info_to_yaml(overhead_camera_info(settings))
    data[READOUT_KEY] = float(settings.readout_s)
    dump_yaml(camera_path, data)
    if boat_path is not None and settings.marker_height_m > 0.0:
        boat = dict(load_yaml(boat_path))
        markers = dict(boat.get("overhead_markers") or {})
        markers["height"] = float(settings.marker_height_m)
        boat["overhead_markers"] = markers
        dump_yaml(boat_path, boat)
    if world_path is not None and settings.dock_roof:
        world = dict(load_yaml(world_path))
        # The renderer draws the roof on the water plane's homography: height 0.
        roof_m = dock_roof_m(load_world(world_path))
        world["overhead_occluders"] = [{"polygon": [[float(x), float(y)] for x, y in roof_m],
                                        "height": 0.0}]
        dump_yaml(world_path, world)


def write_overhead_video(path: Path, csv_path: Path, views: list[DroneView],
                         frame_for: Callable[[DroneView], Image],
                         settings: OverheadSettings,
                         visible_for: Callable[[DroneView], bool] | None = None) -> None:
    """Encode the frames as an MP4 (mp4v) and write the drone's pose per frame as CSV.

    The CSV's h11..h33 are the water plane's map (x, y, 1) -> pixel homography, and
    markers_visible (1/0, empty if unknown) whether both markers are in view.

    Args:
        path: the .mp4 to write.
        csv_path: the per-frame drone pose CSV.
        views: the drone per frame.
        frame_for: renders the frame of a view.
        settings: size and rate.
        visible_for: whether both markers are in view at a view (None: not recorded).

    Raises:
        ToolError: if OpenCV cannot open an mp4v writer.
    """
    partial = path.with_name(f".{path.name}.partial.mp4")
    writer = cv2.VideoWriter(str(partial), cv2.VideoWriter.fourcc(*"mp4v"), settings.fps,
                             (settings.width_px, settings.height_px))
    if not writer.isOpened():
        raise ToolError(f"{path}: OpenCV cannot write mp4v video")
    rows = ["frame,stamp_ns,drone_x_m,drone_y_m,drone_z_m,drone_yaw_rad,metres_per_px,"
            "h11,h12,h13,h21,h22,h23,h31,h32,h33,markers_visible"]
    try:
        for index, view in enumerate(views):
            writer.write(frame_for(view))
            H = view.homography(settings).reshape(-1)
            visible = "" if visible_for is None else str(int(visible_for(view)))
            rows.append(f"{index},{view.stamp_ns},{view.x_m:.6f},{view.y_m:.6f},"
                        f"{settings.altitude_m:.3f},{view.yaw_rad:.8f},"
                        f"{settings.metres_per_px:.6f}," + ",".join(f"{v:.10g}" for v in H)
                        + f",{visible}")
    finally:
        writer.release()
    partial.replace(path)
    atomic_write_text(csv_path, "\n".join(rows) + "\n")
