"""The fast camera model: project the world's tag corners through the lens, add noise.

A minimal model until the docking Monte Carlo's camera model (tools/docking) lands in
main; it produces what a detector would: per visible tag, four corners in raw pixels in
berth's convention (official order TL, TR, BR, BL; OpenCV pixel centres), which the live
runner feeds to the replay pipeline's `on_detections`.

Frames travel to `berth live --source sim` as one JSON datagram each over UDP (the
camera is a separate device from the autopilot on the real boat too): the live runner
sends any datagram to subscribe and the camera answers to the newest subscriber.
"""

from __future__ import annotations

import json
import socket
from dataclasses import dataclass

import numpy as np

from tags.camera import CameraModel
from tags.layout import TagLayout
from tags.types import Pose3, TagCornerDetection, TagDetections

__all__ = ["CameraChannel", "FastCamera", "decode_frame", "encode_frame", "project_tags"]


def project_tags(T_map_cam: Pose3, camera: CameraModel, layout: TagLayout,
                 min_side_px: float = 12.0, margin_px: float = 2.0) -> dict[int, np.ndarray]:
    """Return the official-order corners (4x2 px) of every tag the camera sees whole.

    A tag is seen when it faces the camera, all four corners project inside the image
    (with a margin) and its shortest side spans at least `min_side_px`.
    """
    ids, corners_map, centres, normals = _layout_arrays(layout)
    R_map_cam = np.asarray(T_map_cam.rotation().matrix(), dtype=float)
    p_map_cam = np.asarray(T_map_cam.translation(), dtype=float)
    # The tag's +z points toward a viewer: the camera must be on that side.
    facing = np.einsum("ij,ij->i", normals, p_map_cam - centres) > 0
    pts_cam = (corners_map - p_map_cam) @ R_map_cam  # R^T (p - t), row-wise
    width, height = camera.size
    seen: dict[int, np.ndarray] = {}
    candidates = [i for i in range(len(ids))
                  if facing[i] and np.all(pts_cam[4 * i:4 * i + 4, 2] > 0.05)]
    if not candidates:
        return seen
    rows = np.concatenate([np.arange(4 * i, 4 * i + 4) for i in candidates])
    px_all = camera.project(pts_cam[rows])
    for k, i in enumerate(candidates):
        px = px_all[4 * k:4 * k + 4]
        if not np.all(np.isfinite(px)):
            continue
        inside = ((px[:, 0] >= margin_px) & (px[:, 0] <= width - 1 - margin_px)
                  & (px[:, 1] >= margin_px) & (px[:, 1] <= height - 1 - margin_px))
        sides = np.linalg.norm(px - np.roll(px, 1, axis=0), axis=1)
        if np.all(inside) and float(np.min(sides)) >= min_side_px:
            seen[ids[i]] = px
    return seen


_ARRAYS: dict[int, tuple[list[int], np.ndarray, np.ndarray, np.ndarray]] = {}


def _layout_arrays(layout: TagLayout) -> tuple[list[int], np.ndarray, np.ndarray, np.ndarray]:
    """Return ids, corners (4N x 3), centres (N x 3) and normals (N x 3) in map, cached."""
    key = id(layout)
    if key not in _ARRAYS:
        specs = list(layout)
        _ARRAYS[key] = (
            [spec.tag_id for spec in specs],
            np.concatenate([spec.corners_map() for spec in specs]),
            np.array([np.asarray(spec.T_map_tag.translation(), dtype=float) for spec in specs]),
            np.array([np.asarray(spec.T_map_tag.rotation().matrix(), dtype=float)[:, 2]
                      for spec in specs]))
    return _ARRAYS[key]


@dataclass
class FastCamera:
    """Corners of the visible tags with Gaussian pixel noise.

    Attributes:
        camera: the lens.
        layout: the tags of the world.
        T_base_cam: camera optical frame in base_link.
        noise_px: corner noise, 1 sigma, px.
        rng: noise source.
    """

    camera: CameraModel
    layout: TagLayout
    T_base_cam: Pose3
    noise_px: float
    rng: np.random.Generator

    def frame(self, stamp_ns: int, T_map_base: Pose3, blind: bool = False) -> TagDetections:
        """Return the detections of one frame (none when `blind`: tags occluded)."""
        corners: list[TagCornerDetection] = []
        if not blind:
            seen = project_tags(T_map_base.compose(self.T_base_cam), self.camera, self.layout)
            for tag_id, px in sorted(seen.items()):
                noisy = px + self.noise_px * self.rng.standard_normal(px.shape)
                corners.append(TagCornerDetection(tag_id, noisy, decision_margin=80.0))
        return TagDetections(stamp_ns, corners=tuple(corners), frame_id="csi_cam_0_optical")


def encode_frame(detections: TagDetections) -> bytes:
    """Serialise one frame of corner detections for the camera channel."""
    return json.dumps({
        "stamp_ns": detections.stamp_ns,
        "tags": [{"id": c.tag_id, "corners": np.asarray(c.corners_px).ravel().tolist()}
                 for c in detections.corners],
    }).encode()


def decode_frame(payload: bytes) -> TagDetections:
    """Parse a camera-channel datagram (raises ValueError/KeyError when malformed)."""
    data = json.loads(payload)
    corners = tuple(TagCornerDetection(int(t["id"]), np.asarray(t["corners"], float).reshape(4, 2),
                                       decision_margin=80.0) for t in data["tags"])
    return TagDetections(int(data["stamp_ns"]), corners=corners, frame_id="csi_cam_0_optical")


class CameraChannel:
    """The simulator's end of the camera channel: a UDP socket answering its subscriber."""

    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.subscriber: tuple[str, int] | None = None

    def poll_subscribers(self) -> None:
        """Take the newest subscriber from any datagram received."""
        while True:
            try:
                _, address = self.sock.recvfrom(64)
            except (BlockingIOError, OSError):
                return
            self.subscriber = address

    def send(self, detections: TagDetections) -> None:
        """Send a frame to the subscriber, if any."""
        if self.subscriber is not None:
            try:
                self.sock.sendto(encode_frame(detections), self.subscriber)
            except OSError:
                self.subscriber = None

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()
