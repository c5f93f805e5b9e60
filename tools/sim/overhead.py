"""The overhead drone video the thesis filmed for ground truth (State Estimation Validation).

A DJI Mini SE hovered over the pool; a bright yellow circle sat on the dock, a pink dot on
the boat's stern and a green stripe on its bow; colour filtering in HSV found the blobs,
at 2.8 mm per pixel. This is a top-down 2-D rasteriser of that view (cv2 polygons on a
map-to-pixel similarity transform): the drone drifts and yaws slowly, the sun makes a
moving glare spot, and the light level wanders. Each frame's map -> pixel transform is
written beside the video, so ground-truth extraction can be checked against the truth.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from planning.world import WorldConfig
from tags.types import FloatArray, Image
from tags.yamlio import atomic_write_text
from tools.errors import ToolError

__all__ = ["DroneView", "OverheadSettings", "circle_position_map", "cloud_shadow", "drone_views",
           "hard_footage", "render_overhead", "write_overhead_video"]

_YELLOW_BGR = (0, 230, 255)
_PINK_BGR = (180, 60, 255)
_GREEN_BGR = (40, 220, 40)
_WATER_BGR = np.array([170.0, 140.0, 60.0])
_DECK_BGR = (150, 160, 165)
_DOCK_BGR = (90, 110, 130)
_HULL_BGR = (235, 235, 230)
_ROOF_BGR = (70, 70, 80)


@dataclass(frozen=True)
class OverheadSettings:
    """The drone camera and its motion.

    Attributes:
        width_px, height_px: video size, px.
        fps: frame rate, Hz (the thesis extracted 30 Hz).
        metres_per_px: ground sampling distance, m/px (2.8 mm).
        altitude_m: nominal drone height (recorded; the rasteriser is orthographic), m.
        drift_std_m: amplitude of the slow horizontal drift, m.
        yaw_drift_rad: amplitude of the slow yaw wander, rad.
        stern_dot_radius_m, circle_radius_m: marker sizes, m.
        dock_roof: draw a roof over the berth (hard footage: it hides the boat as it
            docks; the reference circle and the pool edges stay in view).
        motion_blur_px: length of the linear motion blur of a gust-shaken frame, px
            (0: none; hard footage).
        motion_blur_fraction: share of frames so shaken (seeded per frame).
        cloud_shadow_depth: light lost in the darkest cloud shadow, 0-1 (0: clear sky;
            hard footage). Shadows are soft patches 1.5-4 m across that the wind carries
            over the pool at `cloud_wind_mps`; `cloud_seed` draws their shapes.
        cloud_wind_mps, cloud_seed: their drift speed (along map +x rotated by 30 deg) and
            shape seed.
        jpeg_quality: every frame round-trips through JPEG at this quality before the
            video encoder (block and ringing artefacts of a drone's recording; 0: off).
    """

    width_px: int = 1920
    height_px: int = 1080
    fps: float = 30.0
    metres_per_px: float = 0.0028
    altitude_m: float = 8.0
    drift_std_m: float = 0.08
    yaw_drift_rad: float = math.radians(4.0)
    stern_dot_radius_m: float = 0.03
    circle_radius_m: float = 0.06
    dock_roof: bool = False
    motion_blur_px: float = 0.0
    motion_blur_fraction: float = 0.1
    cloud_shadow_depth: float = 0.0
    cloud_wind_mps: float = 0.4
    cloud_seed: int = 0
    jpeg_quality: int = 0


def hard_footage(settings: OverheadSettings) -> OverheadSettings:
    """Return `settings` with every hard-footage option of the simulator on.

    For `berth sim --overhead-hard` and the groundtruth benchmark's hard case: the dock
    roof, gust blur on 10 % of the frames, cloud shadows that take half the light, JPEG
    q40 blocking. Not simulated: a tilted (non-nadir) camera and a rolling shutter.
    """
    return dataclasses.replace(settings, dock_roof=True, motion_blur_px=8.0,
                               motion_blur_fraction=0.1, cloud_shadow_depth=0.5,
                               jpeg_quality=40)


@dataclass(frozen=True)
class DroneView:
    """The drone at one video frame.

    Attributes:
        stamp_ns: frame time, ns.
        x_m, y_m: the point below the image centre, in map, m.
        yaw_rad: rotation of the image "up" direction from map +x, CCW, rad.
        gain: global brightness factor.
        glare_u_px, glare_v_px: centre of the sun glare, px.
    """

    stamp_ns: int
    x_m: float
    y_m: float
    yaw_rad: float
    gain: float
    glare_u_px: float
    glare_v_px: float

    def map_to_pixel(self, settings: OverheadSettings) -> FloatArray:
        """Return the 2x3 affine mapping map (x, y, 1) to pixels (u, v).

        Image up is the drone's forward direction (map +x when yaw is 0), image right
        is its right (map -y): u = cu - (q_y / s), v = cv - (q_x / s) with
        q = R(-yaw) (p - c).
        """
        s = settings.metres_per_px
        c, sn = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        cu, cv = 0.5 * (settings.width_px - 1), 0.5 * (settings.height_px - 1)
        # q_x = c dx + s dy, q_y = -s dx + c dy (rotate into the drone's axes).
        a = np.array([[sn / s, -c / s, 0.0], [-c / s, -sn / s, 0.0]])
        a[0, 2] = cu - (a[0, 0] * self.x_m + a[0, 1] * self.y_m)
        a[1, 2] = cv - (a[1, 0] * self.x_m + a[1, 1] * self.y_m)
        return a


def drone_views(stamps_ns: FloatArray, world: WorldConfig, settings: OverheadSettings,
                rng: np.random.Generator) -> list[DroneView]:
    """Draw the drone's slow drift, yaw wander, lighting and glare for each frame.

    Drift and yaw are sums of two slow sinusoids (periods 20-60 s) with seeded phases,
    about the pool's centre; the gain wanders slowly between about 0.8 and 1.15 (clouds).
    """
    t = (np.asarray(stamps_ns, dtype=np.int64) - int(stamps_ns[0])) * 1e-9
    pool = world.pool
    centre = (0.5 * (pool.x_min_m + pool.x_max_m), 0.5 * (pool.y_min_m + pool.y_max_m))

    def wander(amplitude: float) -> FloatArray:
        periods = rng.uniform(20.0, 60.0, 2)
        phases = rng.uniform(0.0, 2.0 * math.pi, 2)
        weights = rng.uniform(0.4, 0.6, 2)
        out: FloatArray = np.zeros_like(t)
        for weight, period, phase in zip(weights, periods, phases):
            out += amplitude * weight * np.sin(2.0 * math.pi * t / period + phase)
        return out

    dx, dy, yaw = wander(settings.drift_std_m), wander(settings.drift_std_m), wander(
        settings.yaw_drift_rad)
    gain = 1.0 + wander(0.15) + 0.02 * np.sin(2.0 * math.pi * t / 3.7)
    glare_u = settings.width_px * (0.7 + wander(0.08))
    glare_v = settings.height_px * (0.3 + wander(0.06))
    return [DroneView(int(s), centre[0] + float(dx[i]), centre[1] + float(dy[i]),
                      float(yaw[i]), float(gain[i]), float(glare_u[i]), float(glare_v[i]))
            for i, s in enumerate(np.asarray(stamps_ns, dtype=np.int64))]


# OpenCV's anti-aliased fill draws a 1 px anti-aliased outline around the polygon, which
# grows every shape by half a pixel; convex shapes are inset by that much (and circles'
# radii shrunk) so each drawn edge's 50 % level sits on the true edge, where the truth
# (the per-frame transform in overhead.csv) says it is.
_AA_GROWTH_PX = 0.5


def _inset(px: FloatArray, amount_px: float) -> FloatArray:
    """Return a convex polygon (N, 2) with every edge moved `amount_px` inward."""
    x, y = px[:, 0], px[:, 1]
    area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    edge = np.roll(px, -1, axis=0) - px
    edge /= np.linalg.norm(edge, axis=1, keepdims=True)
    # Inward normal of edge i (P_i -> P_i+1): left of the edge for a CCW (area > 0) polygon.
    inward = np.column_stack([-edge[:, 1], edge[:, 0]]) * (1.0 if area > 0 else -1.0)
    base = px + amount_px * inward
    out = np.empty_like(px)
    for i in range(len(px)):
        j = i - 1  # vertex i joins edge j = i-1 and edge i
        # base_j + s d_j = base_i + t d_i, solved for s.
        m = np.column_stack([edge[j], -edge[i]])
        s_t = np.linalg.solve(m, base[i] - base[j])
        out[i] = base[j] + s_t[0] * edge[j]
    return out


def _poly(points_map: FloatArray, affine: FloatArray) -> np.ndarray:
    pts = np.asarray(points_map, dtype=float).reshape(-1, 2)
    px = pts @ affine[:, :2].T + affine[:, 2]
    if len(px) >= 3:
        px = _inset(px, _AA_GROWTH_PX)
    # cv2 draws with 4 fractional bits: sub-pixel accurate edges for the blob centroids.
    out: np.ndarray = np.round(px * 16.0).astype(np.int32).reshape(-1, 1, 2)
    return out


def _box(x0: float, x1: float, y0: float, y1: float) -> FloatArray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def circle_position_map(world: WorldConfig) -> FloatArray:
    """Return where the yellow reference circle sits on the dock, (x, y) in map, m."""
    dock = world.dock
    x = 0.5 * (world.pool.x_min_m + 0.0)
    y = 0.5 * (dock.half_width_m + dock.finger_thickness_m + dock.face_half_width_m)
    return np.array([x, y])


def render_overhead(view: DroneView, world: WorldConfig, boat_xy_heading: tuple[float, float,
                    float], boat_length_m: float, boat_beam_m: float,
                    settings: OverheadSettings, noise: np.random.Generator) -> Image:
    """Rasterise one overhead frame (BGR uint8).

    Args:
        view: the drone at this frame.
        world: pool and dock.
        boat_xy_heading: base_link (x m, y m, heading rad) in map.
        boat_length_m, boat_beam_m: hull size, m.
        settings: camera settings.
        noise: generator for sensor noise.
    """
    h, w = settings.height_px, settings.width_px
    affine = view.map_to_pixel(settings)
    image = np.empty((h, w, 3), dtype=np.uint8)
    image[:] = (120, 125, 120)  # grass and paving around the pool
    pool, dock = world.pool, world.dock
    margin = 0.25
    cv2.fillPoly(image, [_poly(_box(pool.x_min_m - margin, pool.x_max_m + margin,
                                    pool.y_min_m - margin, pool.y_max_m + margin), affine)],
                 _DECK_BGR, cv2.LINE_AA, 4)
    cv2.fillPoly(image, [_poly(_box(pool.x_min_m, pool.x_max_m, pool.y_min_m, pool.y_max_m),
                               affine)], tuple(int(v) for v in _WATER_BGR), cv2.LINE_AA, 4)
    # The dock: a block from the wall to the mouth (x = 0) with the berth cut out of it.
    water = tuple(int(v) for v in _WATER_BGR)
    cv2.fillPoly(image, [_poly(_box(pool.x_min_m, 0.0, -dock.face_half_width_m,
                                    dock.face_half_width_m), affine)], _DOCK_BGR, cv2.LINE_AA, 4)
    cv2.fillPoly(image, [_poly(_box(dock.back_x_m, 0.0, -dock.half_width_m, dock.half_width_m),
                               affine)], water, cv2.LINE_AA, 4)
    # The yellow reference circle on top of the dock, beside the berth.
    centre_px = _poly(circle_position_map(world), affine).reshape(2)
    cv2.circle(image, (int(centre_px[0]), int(centre_px[1])),
               round((settings.circle_radius_m / settings.metres_per_px - _AA_GROWTH_PX) * 16),
               _YELLOW_BGR, -1, cv2.LINE_AA, 4)
    # The hull: a pointed-bow outline around base_link, then the markers.
    x, y, heading = boat_xy_heading
    c, s = math.cos(heading), math.sin(heading)
    half_l, half_b = 0.5 * boat_length_m, 0.5 * boat_beam_m
    hull_body = np.array([[-half_l, -half_b], [0.6 * half_l, -half_b], [half_l, 0.0],
                          [0.6 * half_l, half_b], [-half_l, half_b]])
    rot = np.array([[c, -s], [s, c]])

    def to_map(body: FloatArray) -> FloatArray:
        out: FloatArray = np.asarray(body) @ rot.T + np.array([x, y])
        return out

    cv2.fillPoly(image, [_poly(to_map(hull_body), affine)], _HULL_BGR, cv2.LINE_AA, 4)
    stripe = _box(0.55 * half_l, 0.7 * half_l, -0.8 * half_b, 0.8 * half_b)
    cv2.fillPoly(image, [_poly(to_map(stripe), affine)], _GREEN_BGR, cv2.LINE_AA, 4)
    stern_px = _poly(to_map(np.array([[-0.75 * half_l, 0.0]])), affine).reshape(2)
    cv2.circle(image, (int(stern_px[0]), int(stern_px[1])),
               round((settings.stern_dot_radius_m / settings.metres_per_px - _AA_GROWTH_PX) * 16),
               _PINK_BGR, -1, cv2.LINE_AA, 4)
    if settings.dock_roof:
        # The roof spans the berth and its fingers, from the back wall to the mouth.
        roof_half_m = dock.half_width_m + dock.finger_thickness_m
        cv2.fillPoly(image, [_poly(_box(dock.back_x_m, 0.0, -roof_half_m, roof_half_m),
                                   affine)], _ROOF_BGR, cv2.LINE_AA, 4)
    # Lighting: global gain x vignette (x cloud shadows), a sun glare spot, then sensor noise.
    light = _vignette(w, h) * np.float32(view.gain)
    if settings.cloud_shadow_depth > 0:
        light = light * cloud_shadow(view, settings)
    out = image.astype(np.float32)
    out *= light[:, :, None]
    _add_glare(out, view.glare_u_px, view.glare_v_px, 0.06 * w, 200.0)
    if settings.motion_blur_px > 0 and noise.random() < settings.motion_blur_fraction:
        out = _motion_blur(out, settings.motion_blur_px, float(noise.uniform(0.0, math.pi)))
    # A bank of noise frames picked per frame keeps the noise cheap and still random.
    bank = _noise_bank(w, h)
    out += bank[int(noise.integers(len(bank)))]
    frame: Image = np.clip(out, 0, 255).astype(np.uint8)
    if settings.jpeg_quality > 0:
        ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY,
                                                int(settings.jpeg_quality)])
        decoded = cv2.imdecode(data, cv2.IMREAD_COLOR) if ok else None
        if decoded is not None:
            frame = np.asarray(decoded, dtype=np.uint8)
    return frame


@functools.lru_cache(maxsize=4)
def _cloud_waves(seed: int) -> tuple[FloatArray, FloatArray]:
    """Wave vectors (rad/m, (6, 2)) and phases of the seeded cloud-shadow field."""
    rng = np.random.default_rng(seed)
    wavelength = rng.uniform(1.5, 4.0, 6)
    direction = rng.uniform(0.0, math.pi, 6)
    k = (2.0 * math.pi / wavelength)[:, None] * np.column_stack([np.cos(direction),
                                                                  np.sin(direction)])
    return k, rng.uniform(0.0, 2.0 * math.pi, 6)


def cloud_shadow(view: DroneView, settings: OverheadSettings, step_px: int = 8
                 ) -> np.ndarray:
    """Return the (h, w) light factor of the cloud shadows on the ground at this frame.

    The field lives in map coordinates (shadows lie on the ground and move with the wind,
    not with the drone): a sum of six seeded plane waves, soft-thresholded into patches,
    evaluated every `step_px` pixels and interpolated (shadows have no sharp edges).
    """
    h, w = settings.height_px, settings.width_px
    affine = view.map_to_pixel(settings)
    inverse = np.linalg.inv(affine[:, :2])
    us, vs = np.meshgrid(np.arange(0, w + step_px, step_px, dtype=float),
                         np.arange(0, h + step_px, step_px, dtype=float))
    uv = np.stack([us - affine[0, 2], vs - affine[1, 2]], axis=-1)
    xy = uv @ inverse.T
    t_s = view.stamp_ns * 1e-9
    wind = settings.cloud_wind_mps * np.array([math.cos(math.pi / 6), math.sin(math.pi / 6)])
    k, phases = _cloud_waves(settings.cloud_seed)
    field = np.mean(np.sin((xy - wind * t_s) @ k.T + phases), axis=-1)
    patch = np.clip((field - 0.05) / 0.3, 0.0, 1.0)
    patch = patch * patch * (3.0 - 2.0 * patch)  # smoothstep: soft shadow edges
    coarse = (1.0 - settings.cloud_shadow_depth * patch).astype(np.float32)
    fine = cv2.resize(coarse, (coarse.shape[1] * step_px, coarse.shape[0] * step_px),
                      interpolation=cv2.INTER_LINEAR)
    out: np.ndarray = fine[:h, :w]
    return out


def _motion_blur(image: np.ndarray, length_px: float, angle_rad: float) -> np.ndarray:
    """Return the image smeared along `angle_rad` by a line kernel `length_px` long."""
    size = 2 * math.ceil(0.5 * length_px) + 1
    kernel = np.zeros((size, size), dtype=np.float32)
    c = 0.5 * (size - 1)
    dx, dy = 0.5 * length_px * math.cos(angle_rad), 0.5 * length_px * math.sin(angle_rad)
    cv2.line(kernel, (round((c - dx) * 16), round((c - dy) * 16)),
             (round((c + dx) * 16), round((c + dy) * 16)), 1.0, 1, cv2.LINE_AA, 4)
    kernel /= float(kernel.sum())
    out: np.ndarray = cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REPLICATE)
    return out


@functools.lru_cache(maxsize=2)
def _vignette(width: int, height: int) -> np.ndarray:
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    out: np.ndarray = (1.0 - 0.25 * (((xx - width / 2) / (width / 2)) ** 2
                                     + ((yy - height / 2) / (height / 2)) ** 2))
    return out.astype(np.float32)


@functools.lru_cache(maxsize=2)
def _noise_bank(width: int, height: int, count: int = 6, std: float = 3.0
                ) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(20211220)
    return tuple(rng.standard_normal((height, width, 1), dtype=np.float32) * np.float32(std)
                 for _ in range(count))


def _add_glare(out: np.ndarray, u_px: float, v_px: float, sigma_px: float, peak: float
               ) -> None:
    """Add a Gaussian glare spot in place, only over the window where it is visible."""
    h, w = out.shape[:2]
    reach = 3.0 * sigma_px
    u0, u1 = max(0, int(u_px - reach)), min(w, int(u_px + reach) + 1)
    v0, v1 = max(0, int(v_px - reach)), min(h, int(v_px + reach) + 1)
    if u0 >= u1 or v0 >= v1:
        return
    yy, xx = np.mgrid[v0:v1, u0:u1].astype(np.float32)
    spot = peak * np.exp(-((xx - u_px) ** 2 + (yy - v_px) ** 2) / np.float32(sigma_px**2))
    out[v0:v1, u0:u1] += spot[:, :, None]


def write_overhead_video(path: Path, csv_path: Path, views: list[DroneView],
                         frame_for: Callable[[DroneView], Image],
                         settings: OverheadSettings) -> None:
    """Encode the frames as an MP4 (mp4v) and write the drone's pose per frame as CSV.

    Args:
        path: the .mp4 to write.
        csv_path: the per-frame drone pose CSV.
        views: the drone per frame.
        frame_for: renders the frame of a view.
        settings: size and rate.

    Raises:
        ToolError: if OpenCV cannot open an mp4v writer.
    """
    partial = path.with_name(f".{path.name}.partial.mp4")
    writer = cv2.VideoWriter(str(partial), cv2.VideoWriter.fourcc(*"mp4v"), settings.fps,
                             (settings.width_px, settings.height_px))
    if not writer.isOpened():
        raise ToolError(f"{path}: OpenCV cannot write mp4v video")
    rows = ["frame,stamp_ns,drone_x_m,drone_y_m,drone_z_m,drone_yaw_rad,metres_per_px,"
            "a11,a12,a13,a21,a22,a23"]
    try:
        for index, view in enumerate(views):
            writer.write(frame_for(view))
            a = view.map_to_pixel(settings).reshape(-1)
            rows.append(f"{index},{view.stamp_ns},{view.x_m:.6f},{view.y_m:.6f},"
                        f"{settings.altitude_m:.3f},{view.yaw_rad:.8f},"
                        f"{settings.metres_per_px:.6f}," + ",".join(f"{v:.8f}" for v in a))
    finally:
        writer.release()
    partial.replace(path)
    atomic_write_text(csv_path, "\n".join(rows) + "\n")
