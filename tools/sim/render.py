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
import dataclasses
import itertools
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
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
    optical_blur,
    to_uint8,
)
from tools.sim.rays import LensField, lens_field, pixel_grid, project_rays, unproject_pixels
from tools.sim.scene import Hits, Material, RaycastScene, build_scene
from tools.sim.shading import LightingConfig, make_textures, shade

__all__ = ["Renderer", "TagTruth", "main"]

F32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]

# Samples per side of a pixel on a tag edge (4x4, multi-jittered: 17 coverage levels
# for any edge, 1/16 px steps for edges along the pixel grid).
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


def _subpixel_offsets(count: int) -> tuple[F32Array, F32Array]:
    # count x count multi-jittered offsets in (-0.5, 0.5) px (Chiu, Shirley, Wang 1994):
    # stratified in the coarse grid, and every sample in its own one of count^2 columns
    # and rows, so edges along the pixel grid resolve to 1/count^2 px, not 1/count.
    i, j = np.meshgrid(np.arange(count), np.arange(count), indexing="ij")
    du = (i + (j + 0.5) / count) / count - 0.5
    dv = (j + (i + 0.5) / count) / count - 0.5
    return du.reshape(-1).astype(np.float32), dv.reshape(-1).astype(np.float32)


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
        threads: worker threads for the primary pass (capped at the CPU count).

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
        threads: int = 2,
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
        # Rays of the pixels inside the image circle only ("valid" pixels), stored as
        # (3, N) component rows so per-pixel maths runs on contiguous arrays.
        self._valid_index, self._rays_cam, self._drays_du, self._drays_dv = self._pixel_rays()
        # Natural fisheye falloff, strongest at the rim of the field.
        theta = np.arccos(np.clip(self._rays_cam[2], -1.0, 1.0))
        falloff = 1.0 - self.photometric.vignetting * (theta / self.field.max_theta_rad) ** 2
        self._vignette = np.clip(falloff, 0.0, 1.0).astype(np.float32)
        self._threads = max(1, min(threads, os.cpu_count() or 1))
        self._pool = ThreadPoolExecutor(self._threads) if self._threads > 1 else None
        self._sub_fine = _subpixel_offsets(_SUPERSAMPLE)
        self._sub_coarse = _subpixel_offsets(2)

    # -- rays ------------------------------------------------------------------------

    def _pixel_rays(self) -> tuple[npt.NDArray[np.int64], F32Array, F32Array, F32Array]:
        width, height = self.camera.size
        pixels = pixel_grid(width, height).reshape(-1, 2).astype(np.float64)
        rays, valid = unproject_pixels(self.camera, pixels, self.field)
        index = np.nonzero(valid)[0]
        pixels = pixels[index]
        # Sub-pixel rays come from a first-order expansion about the pixel centre; the
        # lens' second derivative over a quarter pixel moves a ray by < 1e-3 px.
        derivatives = []
        for step in ((0.5, 0.0), (0.0, 0.5)):
            plus, ok_plus = unproject_pixels(self.camera, pixels + step, self.field)
            minus, ok_minus = unproject_pixels(self.camera, pixels - step, self.field)
            derivative = plus - minus
            derivative[~(ok_plus & ok_minus)] = 0.0
            derivatives.append(np.ascontiguousarray(derivative.T, dtype=np.float32))
        rays_valid = np.ascontiguousarray(rays[index].T, dtype=np.float32)
        return index, rays_valid, derivatives[0], derivatives[1]

    @staticmethod
    def _rotate(R: F32Array, v: F32Array) -> F32Array:
        # R v for (3, N) component rows: nine fused row operations, no (N, 3) matmul.
        return np.stack([R[i, 0] * v[0] + R[i, 1] * v[1] + R[i, 2] * v[2] for i in range(3)])

    def _T_map_cam(self, T_map_base: Pose3) -> tuple[F32Array, F32Array]:
        T = T_map_base.compose(self.T_base_cam)
        return (np.asarray(T.rotation().matrix(), dtype=np.float32),
                np.asarray(T.translation(), dtype=np.float32))

    # -- rendering -------------------------------------------------------------------

    def _shade_rays(self, origin_map: F32Array, dirs_map: F32Array, stamp_ns: int,
                    tag_candidates: npt.NDArray[np.int64] | None = None
                    ) -> tuple[F32Array, Hits]:
        hits = self.scene.cast(origin_map, dirs_map, tag_candidates)
        sun_visible = None
        if self.lighting.sun_shadows:
            sun = self.lighting.sun_direction_map
            # Either side of a face may be lit; the occlusion ray settles it.
            rows = np.nonzero(hits.material != Material.NONE)[0]
            sun_visible = np.ones(dirs_map.shape[1], dtype=bool)
            if rows.size:
                points = origin_map + hits.t_m[rows, None] * dirs_map[:, rows].T
                side = np.sign(hits.normal_map[rows] @ sun)[:, None]
                points += _SHADOW_BIAS_M * side * hits.normal_map[rows]
                sun_visible[rows] = ~self.scene.occluded(points, np.broadcast_to(sun, points.shape))
        radiance = shade(hits, origin_map, dirs_map, stamp_ns, self.lighting, self._textures,
                         self._shadows, sun_visible)
        return radiance, hits

    def _tag_candidate_mask(self, T_map_base: Pose3) -> BoolArray:
        # Pixels that may see a tag: the bounding boxes of each tag's projected quad
        # (sampled on a 9x9 grid, grown by the largest gap between samples).
        width, height = self.camera.size
        T_cam_map = T_map_base.compose(self.T_base_cam).inverse()
        R = np.asarray(T_cam_map.rotation().matrix())
        t = np.asarray(T_cam_map.translation())
        mask = np.zeros((height, width), dtype=bool)
        grid = np.linspace(-1.0, 1.0, 9)
        gx, gy = np.meshgrid(grid, grid)
        for quad in self.scene.mesh.tags:
            h = quad.half_extent_m
            local = np.column_stack([gx.ravel() * h, gy.ravel() * h, np.zeros(gx.size)])
            points_map = local @ quad.T_map_tag[:3, :3].T + quad.T_map_tag[:3, 3]
            points_cam = points_map @ R.T + t
            theta = np.arctan2(np.hypot(points_cam[:, 0], points_cam[:, 1]), points_cam[:, 2])
            seen = theta < self.field.max_theta_rad + 0.1
            if not np.any(seen):
                continue
            pixels = project_rays(self.camera, points_cam).reshape(9, 9, 2)
            step = max(float(np.max(np.linalg.norm(np.diff(pixels, axis=0), axis=-1))),
                       float(np.max(np.linalg.norm(np.diff(pixels, axis=1), axis=-1))))
            inside = pixels.reshape(-1, 2)[seen]
            lo = np.floor(inside.min(axis=0) - step - 2.0).astype(int)
            hi = np.ceil(inside.max(axis=0) + step + 2.0).astype(int)
            if not np.all(np.isfinite(pixels)) or np.any(~seen):
                # Part of the quad is beyond the field: grow to the image edge it faces.
                lo = np.minimum(lo, 0) if np.any(~seen) else lo
                hi = np.maximum(hi, (width, height)) if np.any(~seen) else hi
            x0, y0 = max(lo[0], 0), max(lo[1], 0)
            x1, y1 = min(hi[0], width - 1), min(hi[1], height - 1)
            if x0 <= x1 and y0 <= y1:
                mask[y0: y1 + 1, x0: x1 + 1] = True
        return mask.reshape(-1)

    def _shade_parallel(self, origin_map: F32Array, dirs_map: F32Array, stamp_ns: int,
                        tag_candidates: npt.NDArray[np.int64]) -> tuple[F32Array, Hits]:
        # numpy and open3d release the GIL on big arrays: shading the top and bottom of
        # the frame on two threads keeps both cores busy through the numpy passes.
        if self._pool is None:
            return self._shade_rays(origin_map, dirs_map, stamp_ns, tag_candidates)
        n = dirs_map.shape[1]
        cuts = np.linspace(0, n, self._threads + 1).astype(int)
        jobs = []
        for lo, hi in itertools.pairwise(cuts):
            part = tag_candidates[(tag_candidates >= lo) & (tag_candidates < hi)] - lo
            jobs.append(self._pool.submit(self._shade_rays, origin_map, dirs_map[:, lo:hi],
                                          stamp_ns, part))
        results = [job.result() for job in jobs]
        radiance = np.concatenate([r for r, _ in results], axis=1)
        hits = Hits(*(np.concatenate([getattr(h, f.name) for _, h in results])
                      for f in dataclasses.fields(Hits)))
        return radiance, hits

    def radiance(self, T_map_base: Pose3, stamp_ns: int) -> F32Array:
        """Return the antialiased scene radiance (H, W, 3) BGR, linear, before the sensor.

        Args:
            T_map_base: boat pose.
            stamp_ns: time, ns (water ripples move).
        """
        width, height = self.camera.size
        R, origin = self._T_map_cam(T_map_base)
        dirs = self._rotate(R, self._rays_cam)
        candidates = np.nonzero(self._tag_candidate_mask(T_map_base)[self._valid_index])[0]
        radiance, hits = self._shade_parallel(origin, dirs, stamp_ns, candidates)
        tag_edges, other_edges = self._edge_pixels(hits)
        # Tag cells get 4x4 samples (corner accuracy); silhouettes 2x2 (looks only).
        no_tags = np.zeros(0, dtype=np.int64)
        for edges, (sub_du, sub_dv), tag_rays in ((tag_edges, self._sub_fine, None),
                                                  (other_edges, self._sub_coarse, no_tags)):
            if edges.size == 0:
                continue
            k = sub_du.size
            # Sub-ray r(du, dv) = r + du dr/du + dv dr/dv, normalised, then into map.
            sub = (self._rays_cam[:, edges, None]
                   + sub_du[None, None, :] * self._drays_du[:, edges, None]
                   + sub_dv[None, None, :] * self._drays_dv[:, edges, None]).reshape(3, -1)
            sub /= np.sqrt(sub[0] * sub[0] + sub[1] * sub[1] + sub[2] * sub[2])
            # Silhouette pixels have no tag within a pixel: skip the tag scene for them.
            sub_radiance, _ = self._shade_rays(origin, self._rotate(R, sub), stamp_ns,
                                               tag_rays)
            radiance[:, edges] = sub_radiance.reshape(3, edges.size, k).mean(axis=2)
        radiance *= self._vignette[None, :]
        planes = np.zeros((3, height * width), dtype=np.float32)
        planes[:, self._valid_index] = radiance
        image = cv2.merge([plane.reshape(height, width) for plane in planes])
        return np.asarray(image, dtype=np.float32)

    def _edge_pixels(self, hits: Hits) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        # Returns (tag edges, other edges) as indices into the valid pixels.
        width, height = self.camera.size
        # Label = what the pixel centre sees; a pixel whose 8-neighbourhood sees anything
        # else straddles an edge and gets supersampled. Outside the image circle: -1.
        # Labels stay below 2^15 (16 + 2 x tags), so int16 holds them.
        flat = np.full(width * height, -1, dtype=np.int32)
        flat[self._valid_index] = np.where(hits.tag_index >= 0,
                                           16 + 2 * hits.tag_index + hits.white,
                                           hits.material.astype(np.int32))
        label = flat.reshape(height, width).astype(np.int16)
        # A pixel is on an edge when its 3x3 neighbourhood's largest and smallest labels
        # differ (OpenCV's morphology runs this in SIMD over the whole frame).
        kernel = np.ones((3, 3), dtype=np.uint8)
        edge = cv2.dilate(label, kernel) != cv2.erode(label, kernel)
        near_tag = cv2.dilate((label >= 16).astype(np.uint8), kernel) > 0
        flat_edge = edge.reshape(-1)[self._valid_index]
        flat_tag = near_tag.reshape(-1)[self._valid_index]
        return np.nonzero(flat_edge & flat_tag)[0], np.nonzero(flat_edge & ~flat_tag)[0]

    def render(self, T_map_base: Pose3, stamp_ns: int, yaw_rate_radps: float = 0.0,
               exposure: float = 1.0) -> Image:
        """Render one camera frame.

        The sensor applies the seeded exposure schedule (drift and steps) times
        `exposure`, the lens vignetting and point-spread blur, motion blur from the yaw
        rate, shot and read noise (seeded by (seed, stamp_ns): re-rendering a frame gives
        the same pixels), and the tone curve. JPEG compression is left to `photometric.encode_jpeg`.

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
        image = optical_blur(image, config.optical_blur_px)
        image = motion_blur(image, yaw_rate_radps, config.exposure_time_s,
                            float(self.camera.K[0, 0]))
        rng = np.random.default_rng([self.seed, int(stamp_ns) & 0xFFFFFFFFFFFFFFFF])
        image = add_sensor_noise(image, rng, config)
        return to_uint8(image, config.tone_gamma)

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
            hits = self.scene.cast(origin.astype(np.float32), dirs.T.astype(np.float32))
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
        {"WxH": {"fps", "ms_per_frame", "cpu_ms_per_frame", "setup_s"}} per resolution;
        CPU time (all threads) tells the cost when other jobs share the machine.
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
        start, cpu_start = time.perf_counter(), time.process_time()
        for i, pose in enumerate(poses[1:]):
            stamp_ns = (i + 1) * 66_666_667
            encode_jpeg(renderer.render(pose, stamp_ns, yaw_rate_radps=0.3), 85)
        elapsed = time.perf_counter() - start
        cpu_s = time.process_time() - cpu_start
        results[f"{width}x{height}"] = {"fps": frames / elapsed,
                                        "ms_per_frame": 1000.0 * elapsed / frames,
                                        "cpu_ms_per_frame": 1000.0 * cpu_s / frames,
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
