"""The bow camera: ray-cast frames of the pool through the fisheye, and their truth.

`Renderer` precomputes every pixel's ray through the lens once; a frame then costs one
rotation of the ray bundle, two open3d casts (environment, tags), shading, and 4x4
supersampling of the pixels on an edge (tag cells, silhouettes) so that tag corners are
area-sampled rather than staircased. `visible_tags` gives the true corner pixels that
detector accuracy is measured against.

Run `python -m tools.sim.render --bench` for frames/s at 1280x720 and 1920x1080.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
import json
import math
import sys
import time

import gtsam
import numpy as np
import numpy.typing as npt

from planning.world import WorldConfig
from tags.camera import CameraModel
from tags.frames import tag_corners_in_tag_frame
from tags.types import Corners, Image, Pose3
from tools.errors import ToolError
from tools.sim.photometric import (
    PhotometricConfig,
    add_sensor_noise,
    exposure_at,
    make_tag_shadows,
    motion_blur,
    to_uint8,
)
from tools.sim.rays import LensField, lens_field, pixel_grid, project_rays, unproject_pixels
from tools.sim.scene import Hits, Material, RaycastScene, build_scene
from tools.sim.shading import LightingConfig, make_textures, shade

__all__ = ["Renderer", "TagTruth", "main"]

F32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]

# 4x4 stratified sub-pixel offsets, px: a box filter over the pixel's area.
_SUPERSAMPLE = 4
# Shadow rays start this far off the surface so they do not re-hit it, m.
_SHADOW_BIAS_M = 2e-3


@dataclass(frozen=True)
class TagTruth:
    """A tag the camera truly sees, as a perfect detector would report it.

    Attributes:
        tag_id: family id.
        corners_px: (4, 2) true corner pixels, official order (TL, TR, BR, BL), OpenCV
            pixel convention.
        T_cam_tag: true tag pose in the camera optical frame.
        distance_m: camera-to-tag-centre distance, m.
        view_angle_rad: angle between the tag's normal and the direction to the camera.
    """

    tag_id: int
    corners_px: Corners
    T_cam_tag: Pose3
    distance_m: float
    view_angle_rad: float


class Renderer:
    """Render the bow camera's view of the pool.

    Args:
        world: pool, dock and tag layout.
        camera: the lens (any resolution; rays are computed for `camera.size`).
        T_base_cam: camera optical frame in base_link.
        seed: seeds textures, ripples, tag shadows, exposure schedule and noise.
        photometric: sensor model (default: realistic; `PhotometricConfig.ideal()` for
            clean frames).
        lighting: sun, sky and gradient.
        max_field_angle_rad: the lens' half field of view; pixels beyond are black.

    Raises:
        ToolError: for a camera without pixels or an invalid field angle.
    """

    def __init__(
        self,
        world: WorldConfig,
        camera: CameraModel,
        T_base_cam: Pose3,
        seed: int = 0,
        photometric: PhotometricConfig | None = None,
        lighting: LightingConfig | None = None,
        max_field_angle_rad: float = math.radians(80.0),
    ) -> None:
        width, height = camera.size
        if width <= 0 or height <= 0:
            raise ToolError(f"camera has no pixels ({width}x{height})")
        self.world = world
        self.camera = camera
        self.T_base_cam = T_base_cam
        self.seed = int(seed)
        self.photometric = photometric or PhotometricConfig()
        self.lighting = lighting or LightingConfig()
        self.field: LensField = lens_field(camera, max_field_angle_rad)
        self.scene = RaycastScene(build_scene(world))
        static_rng = np.random.default_rng([self.seed, 0x5CE])
        self._textures = make_textures(static_rng)
        self._shadows = make_tag_shadows(world.tags, static_rng, self.photometric)
        self._rays_cam, self._valid, self._drays_du, self._drays_dv = self._pixel_rays()
        # Natural fisheye falloff, strongest at the rim of the field.
        theta = np.arccos(np.clip(self._rays_cam[:, 2], -1.0, 1.0))
        falloff = 1.0 - self.photometric.vignetting * (theta / self.field.max_theta_rad) ** 2
        self._vignette = (np.clip(falloff, 0.0, 1.0) * self._valid).astype(np.float32)
        offsets = (np.arange(_SUPERSAMPLE, dtype=np.float32) + 0.5) / _SUPERSAMPLE - 0.5
        du, dv = np.meshgrid(offsets, offsets)
        self._sub_du, self._sub_dv = du.reshape(-1), dv.reshape(-1)

    # -- rays ------------------------------------------------------------------------

    def _pixel_rays(self) -> tuple[F32Array, BoolArray, F32Array, F32Array]:
        width, height = self.camera.size
        pixels = pixel_grid(width, height).reshape(-1, 2).astype(np.float64)
        rays, valid = unproject_pixels(self.camera, pixels, self.field)
        # Sub-pixel rays come from a first-order expansion about the pixel centre; the
        # lens' second derivative over a quarter pixel moves a ray by < 1e-3 px.
        derivatives = []
        for step in ((0.5, 0.0), (0.0, 0.5)):
            plus, ok_plus = unproject_pixels(self.camera, pixels + step, self.field)
            minus, ok_minus = unproject_pixels(self.camera, pixels - step, self.field)
            derivative = plus - minus
            derivative[~(ok_plus & ok_minus)] = 0.0
            derivatives.append(derivative.astype(np.float32))
        return rays.astype(np.float32), valid, derivatives[0], derivatives[1]

    def _T_map_cam(self, T_map_base: Pose3) -> tuple[F32Array, F32Array]:
        T = T_map_base.compose(self.T_base_cam)
        return (np.asarray(T.rotation().matrix(), dtype=np.float32),
                np.asarray(T.translation(), dtype=np.float32))

    # -- rendering -------------------------------------------------------------------

    def _shade_rays(self, origin_map: F32Array, dirs_map: F32Array, stamp_ns: int
                    ) -> tuple[F32Array, Hits]:
        hits = self.scene.cast(origin_map, dirs_map)
        sun_visible = None
        if self.lighting.sun_shadows:
            sun = self.lighting.sun_direction_map
            lit = (hits.material != Material.NONE) & (hits.normal_map @ sun > 0)
            rows = np.nonzero(lit)[0]
            sun_visible = np.ones(dirs_map.shape[0], dtype=bool)
            if rows.size:
                points = origin_map + hits.t_m[rows, None] * dirs_map[rows]
                points += _SHADOW_BIAS_M * hits.normal_map[rows]
                blocked = self.scene.cast(points, np.broadcast_to(sun, points.shape))
                sun_visible[rows] = ~np.isfinite(blocked.t_m)
        radiance = shade(hits, origin_map, dirs_map, stamp_ns, self.lighting, self._textures,
                         self._shadows, sun_visible)
        return radiance, hits

    def radiance(self, T_map_base: Pose3, stamp_ns: int) -> F32Array:
        """Return the antialiased scene radiance (H, W, 3) BGR, linear, before the sensor.

        Args:
            T_map_base: boat pose.
            stamp_ns: time, ns (water ripples move).
        """
        width, height = self.camera.size
        R, origin = self._T_map_cam(T_map_base)
        dirs = self._rays_cam @ R.T
        radiance, hits = self._shade_rays(origin, dirs, stamp_ns)
        edges = np.nonzero(self._edge_mask(hits).reshape(-1) & self._valid)[0]
        if edges.size:
            k = self._sub_du.size
            # Sub-ray r(du, dv) = r + du dr/du + dv dr/dv, normalised, in map.
            sub = (self._rays_cam[edges, None, :]
                   + self._sub_du[None, :, None] * self._drays_du[edges, None, :]
                   + self._sub_dv[None, :, None] * self._drays_dv[edges, None, :])
            sub = sub.reshape(-1, 3)
            sub /= np.linalg.norm(sub, axis=1, keepdims=True)
            sub_radiance, _ = self._shade_rays(origin, sub @ R.T, stamp_ns)
            radiance[edges] = sub_radiance.reshape(edges.size, k, 3).mean(axis=1)
        radiance *= self._vignette[:, None]
        return radiance.reshape(height, width, 3)

    def _edge_mask(self, hits: Hits) -> BoolArray:
        width, height = self.camera.size
        # Label = what the pixel centre sees; a pixel whose 8-neighbourhood sees
        # anything else straddles an edge and gets supersampled.
        label = np.where(hits.tag_index >= 0, 16 + 2 * hits.tag_index + hits.white,
                         hits.material.astype(np.int32)).reshape(height, width)
        edge = np.zeros((height, width), dtype=bool)
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            # Compare each pixel (y, x) with (y + dy, x + dx); mark both on a change.
            rows_a, rows_b = slice(0, height - dy), slice(dy, height)
            cols_a = slice(0, width - dx) if dx >= 0 else slice(-dx, width)
            cols_b = slice(dx, width) if dx >= 0 else slice(0, width + dx)
            differ = label[rows_a, cols_a] != label[rows_b, cols_b]
            edge[rows_a, cols_a] |= differ
            edge[rows_b, cols_b] |= differ
        return edge

    def render(self, T_map_base: Pose3, stamp_ns: int, yaw_rate_radps: float = 0.0,
               exposure: float = 1.0) -> Image:
        """Render one camera frame.

        The sensor applies the seeded exposure schedule (drift and steps) times
        `exposure`, the lens vignetting, motion blur from the yaw rate, shot and read
        noise (seeded by (seed, stamp_ns): re-rendering a frame gives the same pixels),
        and the tone curve. JPEG compression is left to `photometric.encode_jpeg`.

        Args:
            T_map_base: boat pose at mid-exposure.
            stamp_ns: frame time, ns.
            yaw_rate_radps: camera yaw rate during the exposure, rad/s.
            exposure: extra exposure gain (1.0 = the schedule alone).

        Returns:
            (H, W, 3) uint8 BGR.

        Raises:
            ToolError: for a non-positive exposure.
        """
        if not exposure > 0:
            raise ToolError(f"exposure must be positive, got {exposure}")
        config = self.photometric
        image = self.radiance(T_map_base, stamp_ns)
        image *= np.float32(exposure * exposure_at(stamp_ns, config, self.seed))
        image = motion_blur(image, yaw_rate_radps, config.exposure_time_s,
                            float(self.camera.K[0, 0]))
        rng = np.random.default_rng([self.seed, int(stamp_ns) & 0xFFFFFFFFFFFFFFFF])
        image = add_sensor_noise(image, rng, config)
        return to_uint8(image)

    # -- truth -----------------------------------------------------------------------

    def visible_tags(self, T_map_base: Pose3) -> tuple[TagTruth, ...]:
        """Return the tags the camera sees whole, with their true corner pixels.

        A tag is visible when it faces the camera, all four corners are in front of it,
        inside the image and inside the lens field, and rays to its corners and centre
        reach the tag itself (nothing of the dock or walls in between).

        Args:
            T_map_base: boat pose.

        Returns:
            One `TagTruth` per visible tag, sorted by id.
        """
        width, height = self.camera.size
        T_map_cam = T_map_base.compose(self.T_base_cam)
        T_cam_map = T_map_cam.inverse()
        origin = np.asarray(T_map_cam.translation(), dtype=float)
        out = []
        for index, quad in enumerate(self.scene.mesh.tags):
            T_map_tag = gtsam.Pose3(quad.T_map_tag)
            T_cam_tag = T_cam_map.compose(T_map_tag)
            local = np.vstack([tag_corners_in_tag_frame(quad.size_m), np.zeros((1, 3))])
            points_map = local @ quad.T_map_tag[:3, :3].T + quad.T_map_tag[:3, 3]
            points_cam = (points_map - origin) @ np.asarray(T_map_cam.rotation().matrix())
            to_camera = origin - quad.T_map_tag[:3, 3]
            distance = float(np.linalg.norm(to_camera))
            cos_view = float(quad.T_map_tag[:3, 2] @ to_camera) / max(distance, 1e-12)
            if cos_view <= 0 or np.any(points_cam[:, 2] <= 0):
                continue
            theta = np.arctan2(np.hypot(points_cam[:, 0], points_cam[:, 1]), points_cam[:, 2])
            pixels = project_rays(self.camera, points_cam[:4])
            inside = ((pixels[:, 0] >= 0) & (pixels[:, 0] <= width - 1)
                      & (pixels[:, 1] >= 0) & (pixels[:, 1] <= height - 1))
            if not (np.all(inside) and np.all(theta < self.field.max_theta_rad)):
                continue
            dirs = points_map - origin
            dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
            hits = self.scene.cast(origin.astype(np.float32), dirs.astype(np.float32))
            if not np.all(hits.tag_index == index):
                continue
            out.append(TagTruth(quad.tag_id, pixels, T_cam_tag, distance,
                                math.acos(min(1.0, cos_view))))
        return tuple(out)


# -- benchmark -------------------------------------------------------------------------


def benchmark(resolutions: Sequence[tuple[int, int]] = ((1280, 720), (1920, 1080)),
              frames: int = 20, seed: int = 0) -> dict[str, dict[str, float]]:
    """Time full frames (render + JPEG) along a short arc of poses at each resolution.

    Args:
        resolutions: (width, height) pairs.
        frames: frames timed per resolution (after one warm-up frame).
        seed: renderer seed.

    Returns:
        {"WxH": {"fps", "ms_per_frame", "setup_s"}} per resolution.
    """
    from planning.world import default_dataset_dir, load_world
    from tags.camera_yaml import load_camera_info
    from tags.frames import pose2d_to_pose3
    from tags.rig import load_rig
    from tools.sim.photometric import encode_jpeg

    folder = default_dataset_dir()
    world = load_world(folder / "world.yaml")
    base = CameraModel(load_camera_info(folder / "camera.yaml"))
    rig = load_rig(folder / "boat.yaml")
    results: dict[str, dict[str, float]] = {}
    for width, height in resolutions:
        start = time.perf_counter()
        renderer = Renderer(world, base.scaled(width, height), rig.T_base_cam, seed=seed)
        setup_s = time.perf_counter() - start
        poses = [pose2d_to_pose3(1.2 - 0.04 * i, 0.3 * math.sin(0.2 * i), math.pi + 0.05 * i)
                 for i in range(frames + 1)]
        renderer.render(poses[0], 0)
        start = time.perf_counter()
        for i, pose in enumerate(poses[1:]):
            stamp_ns = (i + 1) * 66_666_667
            encode_jpeg(renderer.render(pose, stamp_ns, yaw_rate_radps=0.3), 85)
        elapsed = time.perf_counter() - start
        results[f"{width}x{height}"] = {"fps": frames / elapsed,
                                        "ms_per_frame": 1000.0 * elapsed / frames,
                                        "setup_s": setup_s}
    return results


def main(argv: Sequence[str] | None = None) -> int:
    """Run the renderer benchmark: `python -m tools.sim.render --bench [--frames N]`."""
    parser = argparse.ArgumentParser(prog="python -m tools.sim.render",
                                     description="Benchmark the pool renderer.")
    parser.add_argument("--bench", action="store_true", help="time frames (render + JPEG)")
    parser.add_argument("--frames", type=int, default=20, help="frames per resolution")
    args = parser.parse_args(argv)
    if not args.bench:
        parser.print_help()
        return 0
    print(json.dumps(benchmark(frames=args.frames), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
