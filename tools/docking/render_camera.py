"""The closed loop's slow camera: rendered fisheye frames through berth's own detector.

`--camera render` in `berth dock-sim`. Each frame is rendered from the true pose by the
simulator's renderer (the one `berth sim` writes bags with: exposure schedule, noise,
motion blur from the yaw rate), JPEG-compressed and decoded as a bag's CompressedImage
would be, and detected by `tags.detect.TagDetector` steered by nothing (every frame a full
pass, the worst case). Its observations go to the estimator exactly as the fast camera's
do, so the two paths differ only in where the corners come from: a spot check of the
fast camera's error model on the same runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from gtsam import Pose3

from planning.world import WorldConfig
from tags.camera import CameraModel
from tags.detect import TagDetector
from tags.types import TagObservation
from tools.sim.photometric import decode_jpeg, encode_jpeg
from tools.sim.render import Renderer

__all__ = ["RenderCamera"]


@dataclass
class RenderCamera:
    """Render, compress and detect one frame per call; count frames and tags.

    Args:
        renderer: the scene renderer (world, lens, T_base_cam, seed).
        detector: berth's detector for the same lens and the world's tags.
        jpeg_quality: the sim's image quality, 1-100.
    """

    renderer: Renderer
    detector: TagDetector
    jpeg_quality: int = 80
    counts: dict[str, int] = field(default_factory=dict)

    @classmethod
    def for_world(cls, world: WorldConfig, camera: CameraModel, T_base_cam: Pose3, seed: int
                  ) -> RenderCamera:
        """Return the camera for a world and lens."""
        return cls(Renderer(world, camera, T_base_cam, seed),
                   TagDetector(camera, world.tags))

    def observe(self, stamp_ns: int, T_map_cam: Pose3, yaw_rate_radps: float,
                speed_mps: float) -> list[TagObservation]:
        """Return the tags berth's detector finds in the frame rendered from `T_map_cam`."""
        del speed_mps  # the renderer blurs by the yaw rate, the dominant term
        T_map_base = T_map_cam.compose(self.renderer.T_base_cam.inverse())
        image = self.renderer.render(T_map_base, stamp_ns, yaw_rate_radps)
        image = decode_jpeg(encode_jpeg(image, self.jpeg_quality))
        found = self.detector.detect(image, stamp_ns)
        self.counts["frames"] = self.counts.get("frames", 0) + 1
        self.counts["detections"] = self.counts.get("detections", 0) + len(found)
        return found
