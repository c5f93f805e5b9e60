"""The fast camera of the closed loop: tag corners projected through the lens, with errors.

Per frame, from the true camera pose (`tools.sim.alvar.visible_tags` decides what could
be seen: range, inside the image, a loose size and angle bound):

- detection: a tag is found with probability
  (1 - dropout_probability) * sigmoid((side - side50) / side_scale)
  * sigmoid((angle50 - angle) / angle_scale), side its shortest projected side in px and
  angle its view angle off the tag's normal. The four parameters were fitted (maximum
  likelihood) to berth's detector on rendered, JPEG-compressed frames along 6 docking
  runs of development seed 11 (1881 tag-frames: half-detection at 12.8 px and at 66 deg);
  the earlier hard cut-offs (10 px, 75 deg, 3 % dropout) saw 1.23x the tags the detector
  found. On development seed 12 the model expects 1.08x the tags found (the old rule
  1.26x); `python -m tools.docking.camera_fit` refits or checks it, and `berth bench
  docking_render` compares the two paths on benchmark seeds;

- corner noise: isotropic Gaussian, `corner_sigma_px` (the detector's measured corner
  noise on rendered frames is a few tenths of a pixel) grown by motion blur;
- dropouts: a tag is lost when the blur (yaw rate x focal length x exposure plus the
  image speed of translation) exceeds `max_blur_px`;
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
from tools.sim.alvar import AlvarNoise, visible_tag_views
from tools.sim.flip_regions import FlipRegion, make_flip_regions

__all__ = ["FastCamera", "FastCameraNoise", "tag_view"]


@dataclass(frozen=True)
class FastCameraNoise:
    """Error model of the fast camera (see the module docstring).

    Attributes:
        corner_sigma_px: corner noise at rest, px.
        exposure_s: exposure time, s (sets the blur).
        max_blur_px: tags are lost above this blur, px.
        dropout_probability: per-tag loss per frame of a large, frontal tag.
        side50_px, side_scale_px: shortest projected side at which half the tags are
            found, and the width of that transition, px.
        angle50_deg, angle_scale_deg: the same for the view angle, deg.
        false_rate_per_frame: probability of one false detection per frame.
        mirrored_flips: draw ar_track_alvar mirrored-branch regions.
        visibility: hard range/size/angle bounds before the soft ones (tools.sim.alvar).
    """

    corner_sigma_px: float = 0.4
    exposure_s: float = 0.008
    max_blur_px: float = 6.0
    dropout_probability: float = 0.04
    side50_px: float = 12.8
    side_scale_px: float = 3.3
    angle50_deg: float = 66.0
    angle_scale_deg: float = 5.6
    false_rate_per_frame: float = 0.01
    mirrored_flips: bool = True
    visibility: AlvarNoise = field(default_factory=lambda: AlvarNoise(
        min_side_px=6.0, max_view_angle_rad=math.radians(85.0)))

    def detection_probability(self, side_px: float, angle_deg: float) -> float:
        """Return the chance a visible tag of this size and view angle is found."""
        size = 1.0 / (1.0 + math.exp(-(side_px - self.side50_px) / self.side_scale_px))
        angle = 1.0 / (1.0 + math.exp(-(self.angle50_deg - angle_deg) / self.angle_scale_deg))
        return (1.0 - self.dropout_probability) * size * angle


def tag_view(camera: CameraModel, T_cam_tag: Pose3, size_m: float,
             projected: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
    """Return a tag's projected corners (4x2 px), shortest side (px) and view angle (deg).

    Args:
        projected: the corners already projected (`visible_tag_views`), or None.
    """
    if projected is None:
        corners_cam = np.array([T_cam_tag.transformFrom(p)
                                for p in tag_corners_in_tag_frame(size_m)])
        projected = np.asarray(camera.project(corners_cam), dtype=float)
    side_px = float(np.linalg.norm(projected - np.roll(projected, 1, axis=0), axis=1).min())
    t_cam = np.asarray(T_cam_tag.translation())
    normal = np.asarray(T_cam_tag.rotation().matrix())[:, 2]
    cos_view = float(normal @ (-t_cam / np.linalg.norm(t_cam)))
    return projected, side_px, math.degrees(math.acos(min(1.0, max(-1.0, cos_view))))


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
        for spec, T_cam_tag, pixels in visible_tag_views(T_map_cam, self.world, self.camera,
                                                         noise.visibility):
            depth = float(np.asarray(T_cam_tag.translation())[2])
            blur = fx * noise.exposure_s * (abs(yaw_rate_radps) + speed_mps / max(depth, 0.1))
            if blur > noise.max_blur_px:
                self._count("blurred")
                continue
            projected, side_px, angle_deg = tag_view(self.camera, T_cam_tag, spec.size_m, pixels)
            if rng.random() >= noise.detection_probability(side_px, angle_deg):
                self._count("dropped")
                continue
            sigma = math.hypot(noise.corner_sigma_px, 0.3 * blur)
            corners = projected + rng.normal(0.0, sigma, (4, 2))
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
