"""The overhead drone video the thesis filmed for ground truth (State Estimation Validation).

A DJI Mini SE hovered over the pool; a bright yellow circle sat on the dock, a pink dot on
the boat's stern and a green stripe on its bow; colour filtering in HSV found the blobs,
at 2.8 mm per pixel. This is a rasteriser of that view (cv2 polygons through a pinhole
camera's plane homographies: the pool and dock on the water plane, the hull and its
markers on the deck plane `marker_height_m` above it): the drone drifts and yaws slowly,
the sun makes a moving glare spot, and the light level wanders. The camera may be tilted
off nadir, and may read its rows out over `readout_s` (a rolling shutter: the moving boat
is drawn row band by row band at each band's time; the slowly drifting drone is held at
the frame's time). Each frame's water-plane homography and whether both markers are in
view (not under the roof) are written beside the video, so ground-truth extraction can be
checked against the truth.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from planning.world import WorldConfig
from tags.camera import plane_homography
from tags.types import CameraInfo, FloatArray, Image
from tools.sim.overhead_effects import add_glare, motion_blur, noise_bank, shadow_field, vignette

__all__ = [
    "DroneView",
    "OverheadSettings",
    "circle_position_map",
    "cloud_shadow",
    "dock_roof_m",
    "drone_views",
    "hard_footage",
    "markers_visible",
    "overhead_camera_info",
    "render_overhead",
]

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
        metres_per_px: ground sampling distance of a nadir view, m/px (2.8 mm): the focal
            length is altitude_m / metres_per_px px.
        altitude_m: drone height above the water, m.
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
        tilt_pitch_deg, tilt_roll_deg: the camera turned off nadir about its own x (image
            rows) and y (image columns) axes, deg; the gimbal keeps the view's centre on
            the drone's drift point, so the pool stays in view (hard footage).
        marker_height_m: height of the deck (hull and markers) above the water, m
            (0: drawn on the water plane, no parallax).
        readout_s: rolling-shutter readout, s: row r is exposed at the frame's time
            + readout_s * r / height_px (0: a global shutter; hard footage).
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
    tilt_pitch_deg: float = 0.0
    tilt_roll_deg: float = 0.0
    marker_height_m: float = 0.0
    readout_s: float = 0.0

    @property
    def tilted(self) -> bool:
        """Return whether the camera looks off nadir."""
        return self.tilt_pitch_deg != 0.0 or self.tilt_roll_deg != 0.0


def hard_footage(settings: OverheadSettings) -> OverheadSettings:
    """Return `settings` with every hard-footage option of the simulator on.

    For `berth sim --overhead-hard` and the groundtruth benchmark's hard case: the dock
    roof, gust blur on 10 % of the frames, cloud shadows that take half the light, JPEG
    q40 blocking, the camera tilted 10 deg (8 pitch, 6 roll) with the markers 0.1 m above
    the water, and a 30 ms rolling-shutter readout.
    """
    return dataclasses.replace(settings, dock_roof=True, motion_blur_px=8.0,
                               motion_blur_fraction=0.1, cloud_shadow_depth=0.5,
                               jpeg_quality=40, tilt_pitch_deg=8.0, tilt_roll_deg=6.0,
                               marker_height_m=0.1, readout_s=0.03)


def overhead_camera_info(settings: OverheadSettings) -> CameraInfo:
    """Return the drone camera's intrinsics (an ideal pinhole, f = altitude / GSD)."""
    f_px = settings.altitude_m / settings.metres_per_px
    K = np.array([[f_px, 0.0, 0.5 * (settings.width_px - 1)],
                  [0.0, f_px, 0.5 * (settings.height_px - 1)], [0.0, 0.0, 1.0]])
    return CameraInfo(settings.width_px, settings.height_px, K, np.zeros(5), "plumb_bob",
                      "overhead_camera")


# The nadir camera's optical axes in the drone's FLU frame: x right (-left), y toward the
# image bottom (backward, as image up is the drone's forward), z down.
_R_DRONE_NADIR = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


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

    def camera_pose(self, settings: OverheadSettings) -> tuple[FloatArray, FloatArray]:
        """Return the camera's pose (R_cam_map, t_cam_map_m): X_cam = R X_map + t.

        R_map_cam = Rz(yaw) R_drone_nadir R_tilt, R_tilt the pitch about optical x then
        the roll about optical y; the optical axis passes through (x_m, y_m, 0), the
        camera at altitude_m.
        """
        R_tilt = Rotation.from_euler("xy", [settings.tilt_pitch_deg, settings.tilt_roll_deg],
                                     degrees=True).as_matrix()
        R_map_cam = Rotation.from_euler("z", self.yaw_rad).as_matrix() @ _R_DRONE_NADIR @ R_tilt
        axis = R_map_cam[:, 2]
        centre = (np.array([self.x_m, self.y_m, 0.0])
                  - (settings.altitude_m / -axis[2]) * axis)
        R_cam_map: FloatArray = R_map_cam.T
        t_cam_map: FloatArray = -R_cam_map @ centre
        return R_cam_map, t_cam_map

    def homography(self, settings: OverheadSettings, height_m: float = 0.0) -> FloatArray:
        """Return the 3x3 homography taking map (x, y, 1) on the plane z = height_m to px."""
        R, t = self.camera_pose(settings)
        return plane_homography(overhead_camera_info(settings).K, R, t, height_m)

    def map_to_pixel(self, settings: OverheadSettings) -> FloatArray:
        """Return the 2x3 affine mapping map (x, y, 1) to pixels (u, v) of a nadir view.

        Image up is the drone's forward direction (map +x when yaw is 0), image right
        is its right (map -y): u = cu - (q_y / s), v = cv - (q_x / s) with
        q = R(-yaw) (p - c). Exact for an untilted camera on the water plane (where
        `homography` equals it); the tilted view needs `homography`.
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


def _project(points_map: FloatArray, H_px_map: FloatArray) -> FloatArray:
    pts = np.asarray(points_map, dtype=float).reshape(-1, 1, 2)
    out: FloatArray = cv2.perspectiveTransform(pts, H_px_map).reshape(-1, 2)
    return out


def _poly(points_map: FloatArray, H_px_map: FloatArray, row_offset_px: int = 0) -> np.ndarray:
    px = _project(points_map, H_px_map)
    if len(px) >= 3:
        px = _inset(px, _AA_GROWTH_PX)
    px[:, 1] -= row_offset_px
    # cv2 draws with 4 fractional bits: sub-pixel accurate edges for the blob centroids.
    out: np.ndarray = np.round(px * 16.0).astype(np.int32).reshape(-1, 1, 2)
    return out


# A disc is drawn as a 64-gon (its image under a tilted view is an ellipse): the radius
# is short by r (1 - cos(pi / 64)) = 0.1 %, the centre unbiased.
_DISC = np.column_stack([np.cos(np.linspace(0.0, 2.0 * math.pi, 64, endpoint=False)),
                         np.sin(np.linspace(0.0, 2.0 * math.pi, 64, endpoint=False))])


def _disc(centre_m: FloatArray, radius_m: float) -> FloatArray:
    out: FloatArray = np.asarray(centre_m, dtype=float).reshape(1, 2) + radius_m * _DISC
    return out


def _fill(image: Image, shape_m: FloatArray, H_px_map: FloatArray, colour: tuple[int, int, int],
          radius_m: float = 0.0, row_offset_px: int = 0) -> None:
    """Fill a polygon, or (radius_m > 0, shape_m its centre) a disc, anti-aliased."""
    if radius_m > 0.0 and np.all(np.abs(H_px_map[2, :2]) < 1e-12):
        # A nadir view: an exact circle (the image of a disc under a similarity).
        centre = _poly(shape_m, H_px_map, row_offset_px).reshape(2)
        scale = math.sqrt(abs(float(np.linalg.det(H_px_map[:2, :2]))) / H_px_map[2, 2])
        cv2.circle(image, (int(centre[0]), int(centre[1])),
                   round((radius_m * scale - _AA_GROWTH_PX) * 16), colour, -1, cv2.LINE_AA, 4)
        return
    polygon = _disc(shape_m, radius_m) if radius_m > 0.0 else shape_m
    cv2.fillPoly(image, [_poly(polygon, H_px_map, row_offset_px)], colour, cv2.LINE_AA, 4)


def _box(x0: float, x1: float, y0: float, y1: float) -> FloatArray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def circle_position_map(world: WorldConfig) -> FloatArray:
    """Return where the yellow reference circle sits on the dock, (x, y) in map, m."""
    dock = world.dock
    x = 0.5 * (world.pool.x_min_m + 0.0)
    y = 0.5 * (dock.half_width_m + dock.finger_thickness_m + dock.face_half_width_m)
    return np.array([x, y])


def _boat_shapes(pose: FloatArray, boat_length_m: float, boat_beam_m: float,
                 settings: OverheadSettings, dot_polygon: bool = True
                 ) -> list[tuple[FloatArray, tuple[int, int, int]]]:
    """Return the hull, the bow stripe and the stern dot in map (polygons, m) with colours.

    With `dot_polygon` False the dot is its centre (1, 2), to be drawn as a disc.
    """
    x, y, heading = (float(v) for v in pose)
    c, s = math.cos(heading), math.sin(heading)
    half_l, half_b = 0.5 * boat_length_m, 0.5 * boat_beam_m
    rot = np.array([[c, -s], [s, c]])

    def to_map(body: FloatArray) -> FloatArray:
        out: FloatArray = np.asarray(body) @ rot.T + np.array([x, y])
        return out

    hull = np.array([[-half_l, -half_b], [0.6 * half_l, -half_b], [half_l, 0.0],
                     [0.6 * half_l, half_b], [-half_l, half_b]])
    stripe = _box(0.55 * half_l, 0.7 * half_l, -0.8 * half_b, 0.8 * half_b)
    dot = np.array([[-0.75 * half_l, 0.0]])
    if dot_polygon:
        dot = _disc(dot[0], settings.stern_dot_radius_m)
    return [(to_map(hull), _HULL_BGR), (to_map(stripe), _GREEN_BGR), (to_map(dot), _PINK_BGR)]


def dock_roof_m(world: WorldConfig) -> FloatArray:
    """Return the roof over the berth and its fingers, back wall to mouth, in map (m)."""
    dock = world.dock
    roof_half_m = dock.half_width_m + dock.finger_thickness_m
    return _box(dock.back_x_m, 0.0, -roof_half_m, roof_half_m)


def markers_visible(view: DroneView, world: WorldConfig, pose: FloatArray, boat_length_m: float,
                    boat_beam_m: float, settings: OverheadSettings) -> bool:
    """Return whether both markers lie wholly in the frame and clear of the roof (the truth).

    Args:
        view: the drone at this frame.
        world: pool and dock (the roof's place).
        pose: base_link (x m, y m, heading rad) in map at the frame's time.
        boat_length_m, boat_beam_m: hull size, m.
        settings: camera settings (size, tilt, marker height, roof on or off).
    """
    H_deck = view.homography(settings, settings.marker_height_m)
    roof_px = _project(dock_roof_m(world), view.homography(settings)).astype(np.float32)
    w, h = settings.width_px, settings.height_px
    for marker_m, _ in _boat_shapes(np.asarray(pose), boat_length_m, boat_beam_m, settings)[1:]:
        px = _project(marker_m, H_deck)
        if np.any(px < 1.0) or np.any(px[:, 0] > w - 2.0) or np.any(px[:, 1] > h - 2.0):
            return False
        if settings.dock_roof:
            overlap, _ = cv2.intersectConvexConvex(px.astype(np.float32), roof_px)
            if overlap > 0.0:
                return False
    return True


def render_overhead(view: DroneView, world: WorldConfig, boat_xy_heading: tuple[float, float,
                    float] | FloatArray, boat_length_m: float, boat_beam_m: float,
                    settings: OverheadSettings, noise: np.random.Generator) -> Image:
    """Rasterise one overhead frame (BGR uint8).

    Args:
        view: the drone at this frame.
        world: pool and dock.
        boat_xy_heading: base_link (x m, y m, heading rad) in map at the frame's time; or,
            for a rolling shutter, (K, 3) such poses at K >= 2 times evenly spread from the
            frame's time to that + settings.readout_s (heading unwrapped).
        boat_length_m, boat_beam_m: hull size, m.
        settings: camera settings.
        noise: generator for sensor noise.
    """
    h, w = settings.height_px, settings.width_px
    H_water = view.homography(settings)
    image = np.empty((h, w, 3), dtype=np.uint8)
    image[:] = (120, 125, 120)  # grass and paving around the pool
    pool, dock = world.pool, world.dock
    margin = 0.25
    cv2.fillPoly(image, [_poly(_box(pool.x_min_m - margin, pool.x_max_m + margin,
                                    pool.y_min_m - margin, pool.y_max_m + margin), H_water)],
                 _DECK_BGR, cv2.LINE_AA, 4)
    cv2.fillPoly(image, [_poly(_box(pool.x_min_m, pool.x_max_m, pool.y_min_m, pool.y_max_m),
                               H_water)], tuple(int(v) for v in _WATER_BGR), cv2.LINE_AA, 4)
    # The dock: a block from the wall to the mouth (x = 0) with the berth cut out of it.
    water = tuple(int(v) for v in _WATER_BGR)
    cv2.fillPoly(image, [_poly(_box(pool.x_min_m, 0.0, -dock.face_half_width_m,
                                    dock.face_half_width_m), H_water)], _DOCK_BGR,
                 cv2.LINE_AA, 4)
    cv2.fillPoly(image, [_poly(_box(dock.back_x_m, 0.0, -dock.half_width_m, dock.half_width_m),
                               H_water)], water, cv2.LINE_AA, 4)
    # The yellow reference circle on top of the dock, beside the berth.
    _fill(image, circle_position_map(world), H_water, _YELLOW_BGR, settings.circle_radius_m)
    _draw_boat(image, view, np.atleast_2d(np.asarray(boat_xy_heading, dtype=float)),
               boat_length_m, boat_beam_m, settings)
    if settings.dock_roof:
        cv2.fillPoly(image, [_poly(dock_roof_m(world), H_water)], _ROOF_BGR, cv2.LINE_AA, 4)
    # Lighting: global gain x vignette (x cloud shadows), a sun glare spot, then sensor noise.
    light = vignette(w, h) * np.float32(view.gain)
    if settings.cloud_shadow_depth > 0:
        light = light * cloud_shadow(view, settings)
    out = image.astype(np.float32)
    out *= light[:, :, None]
    add_glare(out, view.glare_u_px, view.glare_v_px, 0.06 * w, 200.0)
    if settings.motion_blur_px > 0 and noise.random() < settings.motion_blur_fraction:
        out = motion_blur(out, settings.motion_blur_px, float(noise.uniform(0.0, math.pi)))
    bank = noise_bank(w, h)
    out += bank[int(noise.integers(len(bank)))]
    frame: Image = np.clip(out, 0, 255).astype(np.uint8)
    if settings.jpeg_quality > 0:
        ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY,
                                                int(settings.jpeg_quality)])
        decoded = cv2.imdecode(data, cv2.IMREAD_COLOR) if ok else None
        if decoded is not None:
            frame = np.asarray(decoded, dtype=np.uint8)
    return frame


# Rows per band of a rolling-shutter frame: the boat (<= 2 m/s) moves < 0.1 mm within one.
_BAND_ROWS = 4


def _draw_boat(image: Image, view: DroneView, poses: FloatArray, boat_length_m: float,
               boat_beam_m: float, settings: OverheadSettings) -> None:
    """Draw the hull and its markers, band by band at each band's time if rolling."""
    H_deck = view.homography(settings, settings.marker_height_m)

    def draw(target: Image, pose: FloatArray, row_offset_px: int) -> None:
        shapes = _boat_shapes(pose, boat_length_m, boat_beam_m, settings, dot_polygon=False)
        for i, (shape_m, colour) in enumerate(shapes):
            _fill(target, shape_m, H_deck, colour,
                  settings.stern_dot_radius_m if i == 2 else 0.0, row_offset_px)

    if len(poses) < 2 or settings.readout_s <= 0.0:
        draw(image, poses[0], 0)
        return
    h = settings.height_px
    # The rows the boat can reach during the readout: the hull's image at every pose.
    rows = np.concatenate([_project(_boat_shapes(p, boat_length_m, boat_beam_m,
                                                 settings)[0][0], H_deck)[:, 1] for p in poses])
    first = max(0, math.floor(float(rows.min())) - 2)
    last = min(h, math.ceil(float(rows.max())) + 3)
    sample_s = np.linspace(0.0, settings.readout_s, len(poses))
    for r0 in range(first - first % _BAND_ROWS, last, _BAND_ROWS):
        r1 = min(h, r0 + _BAND_ROWS)
        # Row r is exposed at readout * r / h: the band at its middle row's time.
        t_s = settings.readout_s * 0.5 * (r0 + r1 - 1) / h
        pose = np.array([np.interp(t_s, sample_s, poses[:, i]) for i in range(3)])
        draw(image[r0:r1], pose, r0)


def cloud_shadow(view: DroneView, settings: OverheadSettings, step_px: int = 8
                 ) -> np.ndarray:
    """Return the (h, w) light factor of the cloud shadows on the ground at this frame."""
    return shadow_field(view.homography(settings), view.stamp_ns,
                        (settings.width_px, settings.height_px), settings.cloud_shadow_depth,
                        settings.cloud_wind_mps, settings.cloud_seed, step_px)
