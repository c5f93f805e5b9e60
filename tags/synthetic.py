"""Render official tags through any camera model with known pose: test and bench frames.

Each pixel's ray (through the real lens, fisheye included) is intersected with the tag
plane and the official tag image is sampled there, with supersampling for area
anti-aliasing, so the truth corners are exactly `camera.project` of the tag corners.
Only the pixels inside each tag's projected outline are traced, which keeps a 1080p
frame with a dozen tags in the tens of milliseconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import gtsam
import numpy as np
import numpy.typing as npt

from tags.camera import CameraModel
from tags.family import family_size_cells, official_tag_image
from tags.pose import project_tag_corners
from tags.types import Corners, FloatArray, Image, Pose3

__all__ = ["SyntheticTag", "random_board_pose", "random_tag_scene", "render_checkerboard",
           "render_tags", "textured_background"]


@dataclass(frozen=True)
class SyntheticTag:
    """A tag to render.

    Attributes:
        tag_id: id in the family.
        size_m: black-square side, m.
        T_cam_tag: tag frame in the camera optical frame.
    """

    tag_id: int
    size_m: float
    T_cam_tag: Pose3


def textured_background(
    width: int, height: int, rng: np.random.Generator, mean: float = 120.0
) -> npt.NDArray[np.float64]:
    """Return a smooth random grey background (float, grey levels) of the given size."""
    coarse = rng.uniform(mean - 50.0, mean + 50.0, (height // 40 + 2, width // 40 + 2))
    smooth = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    return np.clip(smooth, 0.0, 255.0)


def _outline_bbox(
    camera: CameraModel, T_cam_tag: Pose3, half_extent_m: float
) -> tuple[int, int, int, int] | None:
    h = half_extent_m
    return _plane_bbox(camera, T_cam_tag, np.array([[-h, -h], [h, -h], [h, h], [-h, h]]))


def render_tags(
    camera: CameraModel,
    tags: Sequence[SyntheticTag],
    background: npt.NDArray[np.float64],
    family: str = "tag36h11",
    supersample: int = 3,
    noise_std: float = 0.0,
    rng: np.random.Generator | None = None,
    blur_sigma_px: float = 0.0,
    gamma: float = 2.2,
) -> tuple[Image, dict[int, Corners]]:
    """Render official tag images (with their white quiet zone) into a frame.

    Args:
        camera: the lens and image size.
        tags: what to draw; later tags occlude earlier ones.
        background: HxW float grey levels (see `textured_background`).
        family: tag family (must have an official table).
        supersample: sub-samples per pixel side (area anti-aliasing).
        noise_std: Gaussian pixel noise, grey levels.
        rng: random generator for the noise.
        blur_sigma_px: optional Gaussian blur (defocus), px, applied in linear light.
        gamma: output tone curve, encoded = linear^(1/gamma) (2.2 like a CSI camera's
            ISP; 1.0 for linear output). Light is mixed (area sampling, blur) linearly.

    Returns:
        (mono uint8 image, truth corners per tag id: 4x2 raw pixels, official order,
        only for tags whose four corners are inside the image).
    """
    image = _to_linear(background, gamma)
    truth: dict[int, Corners] = {}
    w, h = camera.size
    for tag in tags:
        cells_black = family_size_cells(family)
        tag_image = official_tag_image(tag.tag_id, family).astype(np.float64)
        cell_m = tag.size_m / cells_black
        half_total = 0.5 * tag_image.shape[0] * cell_m
        # Tag x right, y up; image columns right, rows down, origin at the top-left.
        _render_plane(image, camera, tag.T_cam_tag, tag_image, cell_m,
                      (-half_total, half_total), False, supersample)
        corners = project_tag_corners(camera, tag.T_cam_tag, tag.size_m)
        if np.all(np.isfinite(corners)) and np.all(corners >= 0) and np.all(
                corners[:, 0] <= w - 1) and np.all(corners[:, 1] <= h - 1):
            truth[tag.tag_id] = corners
    if blur_sigma_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_sigma_px)
    image = _to_encoded(image, gamma)
    if noise_std > 0:
        generator = rng if rng is not None else np.random.default_rng(0)
        image = image + generator.normal(0.0, noise_std, image.shape)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8), truth


def _to_linear(grey: npt.NDArray[np.float64], gamma: float) -> npt.NDArray[np.float64]:
    return np.asarray(255.0 * np.power(np.clip(grey, 0.0, 255.0) / 255.0, gamma))


def _to_encoded(linear: npt.NDArray[np.float64], gamma: float) -> npt.NDArray[np.float64]:
    return np.asarray(255.0 * np.power(np.clip(linear, 0.0, 255.0) / 255.0, 1.0 / gamma))


def random_tag_scene(
    camera: CameraModel,
    rng: np.random.Generator,
    count: int = 8,
    size_m: float = 0.12,
    range_m: tuple[float, float] = (0.5, 4.0),
    max_off_axis_deg: float = 70.0,
    max_tilt_deg: float = 50.0,
    ids: Sequence[int] | None = None,
) -> list[SyntheticTag]:
    """Place up to `count` non-overlapping tags at random, facing the camera roughly.

    Args:
        camera: the lens (the off-axis limit is checked against its image).
        rng: random generator.
        count: tags wanted (fewer when the frame is crowded).
        size_m: black-square side, m.
        range_m: (min, max) distance of the tag centre, m.
        max_off_axis_deg: largest angle of a tag centre from the optical axis, deg.
        max_tilt_deg: largest angle between the tag normal and the line of sight, deg.
        ids: tag ids to use (default 0, 7, 14, ...).

    Returns:
        Tags whose quiet-zone outlines do not overlap in the image.
    """
    chosen: list[SyntheticTag] = []
    boxes: list[tuple[int, int, int, int]] = []
    tag_ids = list(ids) if ids is not None else [7 * i for i in range(count)]
    half_angle = np.radians(max_off_axis_deg)
    tilt = np.radians(max_tilt_deg)
    for _ in range(40 * count):
        if len(chosen) == min(count, len(tag_ids)):
            break
        off_axis = half_angle * np.sqrt(rng.uniform(0.0, 1.0))
        azimuth = rng.uniform(-np.pi, np.pi)
        direction = np.array([np.sin(off_axis) * np.cos(azimuth),
                              np.sin(off_axis) * np.sin(azimuth), np.cos(off_axis)])
        centre = direction * rng.uniform(*range_m)
        # Tag z toward the camera, x roughly along the image x; then tilt and spin.
        z = -direction
        x = np.cross(np.array([0.0, -1.0, 0.0]), z)
        x /= np.linalg.norm(x)
        R = np.column_stack([x, np.cross(z, x), z])
        R = R @ _rot_axis(rng.normal(size=3), rng.uniform(0.0, tilt))
        R = R @ _rot_axis(np.array([0.0, 0.0, 1.0]), rng.uniform(-np.pi, np.pi))
        tag = SyntheticTag(tag_ids[len(chosen)], size_m, gtsam.Pose3(gtsam.Rot3(R), centre))
        cells = family_size_cells("tag36h11")
        box = _outline_bbox(camera, tag.T_cam_tag, 0.5 * size_m * (cells + 2) / cells)
        if box is None:
            continue
        w, h = camera.size
        if box[0] <= 0 or box[1] <= 0 or box[2] >= w or box[3] >= h:
            continue
        if any(box[0] < b[2] and b[0] < box[2] and box[1] < b[3] and b[1] < box[3]
               for b in boxes):
            continue
        boxes.append(box)
        chosen.append(tag)
    return chosen


def _rot_axis(axis: FloatArray, angle_rad: float) -> FloatArray:
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    # Rodrigues: R = I + sin(t) K + (1 - cos(t)) K^2
    return np.asarray(np.eye(3) + np.sin(angle_rad) * K + (1 - np.cos(angle_rad)) * K @ K)


def _render_plane(
    canvas: npt.NDArray[np.float64], camera: CameraModel, T_cam_plane: Pose3,
    texture: npt.NDArray[np.float64], cell_m: float, origin_m: tuple[float, float],
    rows_along_y: bool, supersample: int,
) -> None:
    """Trace the pixels around a planar texture and paint it into `canvas` in place.

    Texture cell (row, col) covers plane x in origin_x + [col, col + 1) * cell_m and y in
    origin_y -/+ [row, row + 1) * cell_m (+ when `rows_along_y`, else - : y up).
    """
    rows, cols = texture.shape
    corners = np.array([[0.0, 0.0], [cols, 0.0], [cols, rows], [0.0, rows]]) * cell_m
    sign = 1.0 if rows_along_y else -1.0
    outline = np.column_stack([origin_m[0] + corners[:, 0], origin_m[1] + sign * corners[:, 1]])
    box = _plane_bbox(camera, T_cam_plane, outline)
    if box is None:
        return
    x0, y0, x1, y1 = box
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    us, vs = np.meshgrid(np.arange(x0, x1, dtype=float), np.arange(y0, y1, dtype=float))
    ou, ov = np.meshgrid(offsets, offsets)
    u = (us[..., None] + ou.ravel()).ravel()
    v = (vs[..., None] + ov.ravel()).ravel()
    rays = camera.unproject(np.column_stack([u, v]))
    R = np.asarray(T_cam_plane.rotation().matrix())
    t = np.asarray(T_cam_plane.translation())
    normal = R[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        # Ray-plane intersection: depth s with n . (s d - t) = 0.
        depth = (normal @ t) / (rays @ normal)
    hit = np.isfinite(depth) & (depth > 0)
    local = (rays * np.where(hit, depth, 0.0)[:, None] - t) @ R
    col = np.floor((local[:, 0] - origin_m[0]) / cell_m)
    row = np.floor(sign * (local[:, 1] - origin_m[1]) / cell_m)
    inside = hit & (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
    n_sub = supersample * supersample
    patch = canvas[y0:y1, x0:x1]
    values = np.repeat(patch.reshape(-1), n_sub)
    values[inside] = texture[row[inside].astype(int), col[inside].astype(int)]
    canvas[y0:y1, x0:x1] = values.reshape(-1, n_sub).mean(axis=1).reshape(patch.shape)


def _plane_bbox(
    camera: CameraModel, T_cam_plane: Pose3, outline_xy_m: FloatArray
) -> tuple[int, int, int, int] | None:
    # Sample the outline densely: fisheye-curved edges bulge past the corners.
    s = np.linspace(0.0, 1.0, 25)[:, None]
    ring = np.concatenate([outline_xy_m[i] + s * (outline_xy_m[(i + 1) % 4] - outline_xy_m[i])
                           for i in range(4)])
    R = np.asarray(T_cam_plane.rotation().matrix())
    t = np.asarray(T_cam_plane.translation())
    px = camera.project(np.column_stack([ring, np.zeros(len(ring))]) @ R.T + t)
    if not np.all(np.isfinite(px)):
        return None
    w, h = camera.size
    x0, y0 = np.floor(px.min(axis=0)).astype(int) - 2
    x1, y1 = np.ceil(px.max(axis=0)).astype(int) + 3
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x1 <= x0 or y1 <= y0:
        return None
    return int(x0), int(y0), int(x1), int(y1)


def render_checkerboard(
    camera: CameraModel, T_cam_board: Pose3, cols: int, rows: int, square_m: float,
    background: npt.NDArray[np.float64], supersample: int = 3, noise_std: float = 0.0,
    rng: np.random.Generator | None = None, gamma: float = 2.2,
) -> tuple[Image, FloatArray]:
    """Render a checkerboard (with a one-square white margin) through the lens.

    The board frame is OpenCV's: inner corner (i, j) at (i * square, j * square, 0),
    i along the `cols` inner corners, j along the `rows`.

    Returns:
        (mono uint8 image, the inner corners' true pixels, (cols * rows) x 2, row-major).
    """
    texture = np.full((rows + 3, cols + 3), 255.0)
    r, c = np.mgrid[1:rows + 2, 1:cols + 2]
    texture[1:rows + 2, 1:cols + 2] = np.where((r + c) % 2 == 0, 0.0, 255.0)
    image = _to_linear(background, gamma)
    _render_plane(image, camera, T_cam_board, texture, square_m,
                  (-2.0 * square_m, -2.0 * square_m), True, supersample)
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    R = np.asarray(T_cam_board.rotation().matrix())
    t = np.asarray(T_cam_board.translation())
    truth = camera.project(np.column_stack([grid, np.zeros(len(grid))]) @ R.T + t)
    image = _to_encoded(image, gamma)
    if noise_std > 0:
        generator = rng if rng is not None else np.random.default_rng(0)
        image = image + generator.normal(0.0, noise_std, image.shape)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8), truth


def random_board_pose(
    rng: np.random.Generator, cols: int, rows: int, square_m: float,
    max_off_axis_deg: float, range_m: tuple[float, float],
) -> Pose3:
    """Draw a checkerboard pose in front of a camera for synthetic calibration views.

    The board centre lies up to `max_off_axis_deg` off the optical axis (vertical spread
    0.6 of horizontal, as a landscape sensor sees), at a range drawn from `range_m`, tilted
    up to 0.5 rad about x and y.

    Args:
        rng: the random generator (consumed in a fixed order: reproducible views).
        cols, rows: inner corners of the board.
        square_m: square side, m.
        max_off_axis_deg: largest angle of the board centre from the axis, deg.
        range_m: (min, max) distance of the board centre, m.

    Returns:
        T_cam_board in OpenCV's board frame (z into the board, y down the rows).
    """
    ang = np.radians(rng.uniform(0.0, max_off_axis_deg))
    az = rng.uniform(-np.pi, np.pi)
    d = np.array([np.sin(ang) * np.cos(az), 0.6 * np.sin(ang) * np.sin(az), np.cos(ang)])
    d /= np.linalg.norm(d)
    z = -d
    x = np.cross([0.0, -1.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, -np.cross(z, x), -z])
    R = R @ gtsam.Rot3.Rx(rng.uniform(-0.5, 0.5)).matrix() @ gtsam.Rot3.Ry(
        rng.uniform(-0.5, 0.5)).matrix()
    half = R @ np.array([(cols - 1) * square_m / 2, (rows - 1) * square_m / 2, 0.0])
    return gtsam.Pose3(gtsam.Rot3(R), d * rng.uniform(*range_m) - half)
