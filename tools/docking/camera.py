"""The fast camera of the closed loop: tag corners projected through the lens, with errors.

Per frame, from the true camera pose (`tools.sim.alvar.visible_tags` decides what is
seen: range, size >= min_side_px, view angle, inside the image):

- corner noise: isotropic Gaussian, `corner_sigma_px` (the detector's measured corner
  noise on rendered frames is a few tenths of a pixel) grown by motion blur;
- dropouts: a tag is lost when the blur (yaw rate x focal length x exposure plus the
  image speed of translation) exceeds `max_blur_px`, and at random with
  `dropout_probability` (glare, a wave crest);
- false detections: with `false_rate_per_frame` a decoded id from the layout at a random
  place and size in the image (the estimators must gate it);
- flips, two mechanisms: (1) IPPE on the *noisy* corners (`tags.pose.solve_tag_ippe`)
  sometimes ranks the wrong branch first, as an iterative PnP does on small, far, frontal
  tags; (2) the mirrored-branch regions of ar_track_alvar (`tools.sim.alvar`
  `make_flip_regions`): inside a region the region's tag reports its solutions in the
  wrong order for the region's hold time.

Corners stay measured (the estimators' corner factors see the true-plus-noise corners);
only the pose solutions carry the flips, which is what an AprilTag detector with IPPE
would hand over. The bundle-level flip (a whole wrong camera, tools/sim/alvar.py bundle
mode) is not modelled here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planning.world import WorldConfig
from tags.camera import CameraModel
from tags.frames import tag_corners_in_tag_frame
from tags.pose import solve_tag_ippe
from tags.types import Pose3, TagObservation
from tools.sim.alvar import AlvarNoise, FlipRegion, make_flip_regions, visible_tags

__all__ = ["FastCamera", "FastCameraNoise"]


@dataclass(frozen=True)
class FastCameraNoise:
    """Error model of the fast camera (see the module docstring).

    Attributes:
        corner_sigma_px: corner noise at rest, px.
        exposure_s: exposure time, s (sets the blur).
        max_blur_px: tags are lost above this blur, px.
        dropout_probability: random per-tag loss per frame.
        false_rate_per_frame: probability of one false detection per frame.
        mirrored_flips: draw ar_track_alvar mirrored-branch regions.
        visibility: range/size/angle limits (tools.sim.alvar).
    """

    corner_sigma_px: float = 0.4
    exposure_s: float = 0.008
    max_blur_px: float = 6.0
    dropout_probability: float = 0.03
    false_rate_per_frame: float = 0.01
    mirrored_flips: bool = True
    visibility: AlvarNoise = field(default_factory=AlvarNoise)


@dataclass
class FastCamera:
    """Stateful per-run camera: its own generator, flip regions and flip episodes.

    Args:
        world: tags and dock.
        camera: the lens.
        noise: the error model.
        rng: the camera's generator (split from the run's seed).
    """

    world: WorldConfig
    camera: CameraModel
    noise: FastCameraNoise
    rng: np.random.Generator
    regions: tuple[FlipRegion, ...] = ()
    _flip_until_s: dict[int, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.noise.mirrored_flips and not self.regions:
            self.regions = make_flip_regions(self.world, self.rng)

    def _count(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

    def observe(self, stamp_ns: int, T_map_cam: Pose3, yaw_rate_radps: float,
                speed_mps: float) -> list[TagObservation]:
        """Return the frame's tag observations from the true camera pose."""
        noise, rng = self.noise, self.rng
        fx = float(self.camera.K[0, 0])
        t_s = stamp_ns * 1e-9
        cam_xy = np.asarray(T_map_cam.translation())[:2]
        out: list[TagObservation] = []
        for spec, T_cam_tag in visible_tags(T_map_cam, self.world, self.camera,
                                            noise.visibility):
            depth = float(np.asarray(T_cam_tag.translation())[2])
            blur = fx * noise.exposure_s * (abs(yaw_rate_radps) + speed_mps / max(depth, 0.1))
            if blur > noise.max_blur_px:
                self._count("blurred")
                continue
            if rng.random() < noise.dropout_probability:
                self._count("dropped")
                continue
            corners_cam = np.array([T_cam_tag.transformFrom(p)
                                    for p in tag_corners_in_tag_frame(spec.size_m)])
            sigma = math.hypot(noise.corner_sigma_px, 0.3 * blur)
            corners = self.camera.project(corners_cam) + rng.normal(0.0, sigma, (4, 2))
            solutions = solve_tag_ippe(corners, spec.size_m, self.camera)
            if not solutions:
                continue
            if self._flipped(spec.tag_id, float(cam_xy[0]), float(cam_xy[1]), t_s) \
                    and len(solutions) == 2:
                solutions = (solutions[1], solutions[0])
                self._count("mirrored_flips")
            out.append(TagObservation(stamp_ns, spec.tag_id, corners, spec.size_m,
                                      tuple(solutions), decision_margin=50.0))
        if rng.random() < noise.false_rate_per_frame:
            false = self._false_detection(stamp_ns)
            if false is not None:
                out.append(false)
                self._count("false")
        return out

    def _flipped(self, tag_id: int, x_m: float, y_m: float, t_s: float) -> bool:
        until = self._flip_until_s.get(tag_id)
        if until is not None and t_s <= until:
            return True
        for region in self.regions:
            if region.tag_id == tag_id and region.contains(x_m, y_m):
                self._flip_until_s[tag_id] = t_s + region.hold_s
                return True
        return False

    def _false_detection(self, stamp_ns: int) -> TagObservation | None:
        width, height = self.camera.size
        specs = list(self.world.tags)
        spec = specs[int(self.rng.integers(len(specs)))]
        side = float(self.rng.uniform(12.0, 60.0))
        cx = float(self.rng.uniform(side, width - side))
        cy = float(self.rng.uniform(side, height - side))
        angle = float(self.rng.uniform(-math.pi, math.pi))
        offsets = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float) * 0.5 * side
        rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
        corners = np.array([cx, cy]) + offsets @ rot.T
        solutions = solve_tag_ippe(corners, spec.size_m, self.camera)
        if not solutions:
            return None
        return TagObservation(stamp_ns, spec.tag_id, corners, spec.size_m, tuple(solutions),
                              decision_margin=20.0)
