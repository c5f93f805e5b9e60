"""The bow camera: ray-cast frames of the pool through the fisheye, and their truth.

`Renderer` precomputes every pixel's ray through the lens once (`pixels.PixelRays`); a
frame then costs one rotation of the ray bundle, the casts (the open-water shortcut,
open3d for the rest, tags), shading, and supersampling of the pixels on an edge: 4x4 on
tags so that corners are area-sampled rather than staircased, 2x2 on silhouettes. The
frame runs in row chunks on a small thread pool (numpy and OpenCV release the GIL;
open3d's cast holds it, so each cast runs on all the pool's cores), and the sensor (blur,
noise, tone curve) in row bands likewise. `visible_tags`
gives the true corner pixels that detector accuracy is measured against.

Run `python -m tools.sim.render --bench` for frames/s at 1280x720 and 1920x1080.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import TypeVar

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
    develop_rows,
    exposure_at,
    frame_filter,
    has_sensor_noise,
    sensor_normals,
)
from tools.sim.pixels import (
    TAG_LABEL_BASE,
    PixelRays,
    edge_pixels,
    pixel_rays,
    rotate,
    subpixel_offsets,
)
from tools.sim.rays import LensField, lens_field, project_rays
from tools.sim.scene import Hits, Material, RaycastScene, build_scene
from tools.sim.shading import LightingConfig, make_textures, shade
from tools.sim.shadows import ShadowBands, make_tag_shadows

__all__ = ["Renderer", "TagTruth", "main"]

F32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]
I64Array = npt.NDArray[np.int64]
_Item = TypeVar("_Item")
_Result = TypeVar("_Result")

# Samples per side of a pixel on a tag edge (4x4, multi-jittered: 17 coverage levels
# for any edge, 1/16 px steps for edges along the pixel grid).
_SUPERSAMPLE = 4
# Shadow rays start this far off the surface so they do not re-hit it, m.
_SHADOW_BIAS_M = 2e-3
# Sub-pixel rays per supersampling job, and image rows per sensor band: pieces small enough to
# balance two threads and stay in cache, large enough that Python's share is small.
_EDGE_RAYS_PER_JOB = 1 << 14
_SENSOR_BAND_ROWS = 48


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


@dataclass(frozen=True)
class _Frame:
    """One frame's pose and the buffers its chunks fill (shared by the workers)."""

    R_map_cam: F32Array
    origin_map: F32Array
    stamp_ns: int
    planes: F32Array
    labels: npt.NDArray[np.int16]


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
        threads: worker threads for a frame (capped at the CPU count); any count gives
            the same pixels.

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
        self._threads = max(1, min(threads, os.cpu_count() or 1))
        # open3d's cast_rays holds the GIL (py-spy --gil: most GIL-held time of a frame
        # is in it), so while one worker casts the other soon waits for the GIL: the cast
        # may as well use every worker's core (same pixels, less CPU, no slower).
        self.scene = RaycastScene(build_scene(world),
                                  nthreads=0 if self._threads == 1 else self._threads)
        static_rng = np.random.default_rng([self.seed, 0x5CE])
        self._textures = make_textures(static_rng)
        self._shadows = ShadowBands(make_tag_shadows(world.tags, static_rng, self.photometric))
        self.pixels: PixelRays = pixel_rays(camera, self.field, self.photometric.vignetting)
        self._chunks = self.pixels.chunks()
        self._bands = [(r, min(r + _SENSOR_BAND_ROWS, height))
                       for r in range(0, height, _SENSOR_BAND_ROWS)]
        self._pool = ThreadPoolExecutor(self._threads) if self._threads > 1 else None
        self._sub_fine = subpixel_offsets(_SUPERSAMPLE)
        self._sub_coarse = subpixel_offsets(2)
        # Each tag's 9x9 grid of sample points over its printed square, (T, 81, 3) map.
        grid = np.linspace(-1.0, 1.0, 9)
        gx, gy = np.meshgrid(grid, grid)
        samples = []
        for quad in self.scene.mesh.tags:
            h = quad.half_extent_m
            local = np.column_stack([gx.ravel() * h, gy.ravel() * h, np.zeros(gx.size)])
            samples.append(local @ quad.T_map_tag[:3, :3].T + quad.T_map_tag[:3, 3])
        self._tag_samples_map = np.array(samples).reshape(-1, grid.size**2, 3)

    @property
    def threads(self) -> int:
        """Worker threads a frame runs on."""
        return self._threads

    def _submit(self, work: Callable[..., _Result], *args: object) -> Future[_Result]:
        # One job on the pool (or run here, as a finished future).
        if self._pool is not None:
            return self._pool.submit(work, *args)
        done: Future[_Result] = Future()
        done.set_result(work(*args))
        return done

    def _map(self, work: Callable[[_Item], None], items: Iterable[_Item]) -> None:
        # Every item on the pool (or here); results are written into shared buffers.
        if self._pool is None:
            for item in items:
                work(item)
        else:
            for _ in self._pool.map(work, items):
                pass

    def _T_map_cam(self, T_map_base: Pose3) -> tuple[F32Array, F32Array]:
        T = T_map_base.compose(self.T_base_cam)
        return (np.asarray(T.rotation().matrix(), dtype=np.float32),
                np.asarray(T.translation(), dtype=np.float32))

    # -- rendering -------------------------------------------------------------------

    def _shade_rays(self, origin_map: F32Array, dirs_map: F32Array, stamp_ns: int,
                    tag_candidates: I64Array | None = None, hits: Hits | None = None
                    ) -> tuple[F32Array, Hits]:
        if hits is None:
            hits = self.scene.cast(origin_map, dirs_map, tag_candidates)
        sun_visible = None
        if self.lighting.sun_shadows:
            sun = self.lighting.sun_direction_map
            # Either side of a face may be lit; the occlusion ray settles it.
            rows = np.nonzero(hits.material != Material.NONE)[0]
            sun_visible = np.ones(dirs_map.shape[1], dtype=bool)
            if rows.size:
                points = origin_map + hits.t_m[rows, None] * np.take(dirs_map, rows, axis=1).T
                normals = np.take(hits.normal_map, rows, axis=1).T
                side = np.sign(normals @ sun)[:, None]
                points += _SHADOW_BIAS_M * side * normals
                sun_visible[rows] = ~self.scene.occluded(points, np.broadcast_to(sun, points.shape))
        radiance = shade(hits, origin_map, dirs_map, stamp_ns, self.lighting, self._textures,
                         self._shadows, sun_visible)
        return radiance, hits

    def _tag_candidate_mask(self, T_map_base: Pose3) -> BoolArray:
        # Pixels that may see a tag: the bounding boxes of each tag's projected quad
        # (sampled on a 9x9 grid, grown by the largest gap between samples). Every tag
        # at once: a Python loop over the tags cost more than the numpy work.
        width, height = self.camera.size
        T_cam_map = T_map_base.compose(self.T_base_cam).inverse()
        R = np.asarray(T_cam_map.rotation().matrix())
        t = np.asarray(T_cam_map.translation())
        mask = np.zeros((height, width), dtype=bool)
        if not self._tag_samples_map.size:
            return mask.reshape(-1)
        points_cam = self._tag_samples_map @ R.T + t
        theta = np.arctan2(np.hypot(points_cam[..., 0], points_cam[..., 1]), points_cam[..., 2])
        count = points_cam.shape[0]
        pixels = project_rays(self.camera, points_cam.reshape(-1, 3)).reshape(count, 9, 9, 2)
        in_field = np.any(theta < self.field.max_theta_rad + 0.1, axis=1)
        # Near straight behind the lens the mapping runs off: the whole frame.
        behind = (np.any(theta > math.pi - 0.2, axis=1)
                  | ~np.all(np.isfinite(pixels), axis=(1, 2, 3)))
        if np.any(in_field & behind):
            mask[:] = True
            return mask.reshape(-1)
        # A fisheye maps on continuously past its field, so the box round every
        # sample's pixel (seen or not) holds the part of the quad that is seen.
        step = np.maximum(np.max(np.linalg.norm(np.diff(pixels, axis=1), axis=-1), axis=(1, 2)),
                          np.max(np.linalg.norm(np.diff(pixels, axis=2), axis=-1), axis=(1, 2)))
        samples = pixels.reshape(count, -1, 2)
        lo = np.floor(samples.min(axis=1) - step[:, None] - 2.0).astype(int)
        hi = np.ceil(samples.max(axis=1) + step[:, None] + 2.0).astype(int)
        for index in np.flatnonzero(in_field):
            x0, y0 = max(lo[index, 0], 0), max(lo[index, 1], 0)
            x1, y1 = min(hi[index, 0], width - 1), min(hi[index, 1], height - 1)
            if x0 <= x1 and y0 <= y1:
                mask[y0: y1 + 1, x0: x1 + 1] = True
        return mask.reshape(-1)

    def _primary(self, frame: _Frame, chunk: tuple[int, int], candidates: BoolArray) -> None:
        # One chunk of rows: cast and shade the pixel centres, label what they see.
        lo, hi = chunk
        dirs = rotate(frame.R_map_cam, self.pixels.rays_cam[:, lo:hi])
        radiance, hits = self._shade_rays(frame.origin_map, dirs, frame.stamp_ns,
                                          np.flatnonzero(candidates[lo:hi]))
        np.multiply(radiance, self.pixels.vignette[lo:hi], out=frame.planes[:, lo:hi])
        labels = frame.labels[lo:hi]
        labels[:] = hits.material
        # Few pixels see a tag: label those alone rather than select over the chunk.
        on_tag = np.flatnonzero(hits.tag_index >= 0)
        labels[on_tag] = TAG_LABEL_BASE + 2 * hits.tag_index[on_tag] + hits.white[on_tag]
        labels[~self.pixels.valid[lo:hi]] = -1

    def _supersample(self, frame: _Frame, pixels: I64Array, kind: str) -> None:
        # Average sub-pixel rays: "cells" land on the one tag all neighbours see,
        # "outline" may hit anything, "silhouette" has no tag within a pixel.
        du, dv = self._sub_coarse if kind == "silhouette" else self._sub_fine
        k = du.size
        dirs = rotate(frame.R_map_cam, self.pixels.sub_rays(pixels, du, dv))
        hits = None
        if kind == "cells":
            tag_index = np.repeat((frame.labels[pixels] - TAG_LABEL_BASE) >> 1, k)
            hits = self.scene.cast_onto_tags(frame.origin_map, dirs, tag_index)
        no_tags = np.zeros(0, dtype=np.int64) if kind == "silhouette" else None
        radiance, _ = self._shade_rays(frame.origin_map, dirs, frame.stamp_ns, no_tags, hits)
        mean = radiance.reshape(3, pixels.size, k).mean(axis=2)
        mean *= self.pixels.vignette[pixels]
        for plane, values in zip(frame.planes, mean):
            plane[pixels] = values

    def _radiance_planes(self, T_map_base: Pose3, stamp_ns: int) -> F32Array:
        # (3, H W) antialiased, vignetted radiance: primary chunks, then edge pixels.
        width, height = self.camera.size
        R, origin = self._T_map_cam(T_map_base)
        frame = _Frame(R, origin, int(stamp_ns), np.empty((3, width * height), np.float32),
                       np.empty(width * height, np.int16))
        candidates = self._tag_candidate_mask(T_map_base)
        self._map(lambda chunk: self._primary(frame, chunk, candidates), self._chunks)
        edges = edge_pixels(frame.labels.reshape(height, width))
        # Costliest kind first (outlines go through the ray caster 16 times a pixel), so
        # that the last jobs, while the other thread idles, are short.
        jobs = []
        for pixels, kind, samples in ((edges.tag_outline, "outline", 16),
                                      (edges.tag_cells, "cells", 16),
                                      (edges.silhouettes, "silhouette", 4)):
            pieces = max(1, -(-pixels.size * samples // _EDGE_RAYS_PER_JOB))
            jobs += [(piece, kind) for piece in np.array_split(pixels, pieces) if piece.size]
        self._map(lambda job: self._supersample(frame, *job), jobs)
        return frame.planes

    def radiance(self, T_map_base: Pose3, stamp_ns: int) -> F32Array:
        """Return the antialiased scene radiance (H, W, 3) BGR, linear, before the sensor.

        Args:
            T_map_base: boat pose.
            stamp_ns: time, ns (water ripples move).
        """
        width, height = self.camera.size
        planes = self._radiance_planes(T_map_base, stamp_ns)
        return np.asarray(cv2.merge([plane.reshape(height, width) for plane in planes]),
                          dtype=np.float32)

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
        width, height = self.camera.size
        # The noise does not depend on the image: draw it on a worker meanwhile.
        rng = np.random.default_rng([self.seed, int(stamp_ns) & 0xFFFFFFFFFFFFFFFF])
        normals: Future[F32Array] | None = None
        if has_sensor_noise(config):
            noise_seed = int(rng.integers(0, 2**31 - 1))
            normals = self._submit(sensor_normals, noise_seed, height, height * width * 3)
        planes = self._radiance_planes(T_map_base, stamp_ns)
        noise = None if normals is None else normals.result()
        sensor = frame_filter(config, yaw_rate_radps, float(self.camera.K[0, 0]),
                              exposure * exposure_at(stamp_ns, config, self.seed))
        image = np.empty((height, width, 3), dtype=np.uint8)
        self._map(lambda band: develop_rows(planes, width, band, sensor, noise, config, image),
                  self._bands)
        return image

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
