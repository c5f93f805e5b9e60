"""The simulated bow camera agrees with berth's conventions: lens, frames, pixels, truth."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from planning.world import WorldConfig, load_world
from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tags.family import aruco_dictionary, to_official_corners
from tags.frames import pose2d_to_pose3, tag_corners_in_tag_frame
from tags.pose import observe_tag, solve_multi_tag_pnp
from tags.rig import RigConfig, load_rig
from tags.types import Pose3, TagObservation
from tools.errors import ToolError
from tools.sim.photometric import PhotometricConfig, decode_jpeg, encode_jpeg
from tools.sim.pixels import rotate
from tools.sim.rays import lens_field, pixel_grid, project_rays, unproject_pixels
from tools.sim.render import Renderer
from tools.sim.scene import Material, RaycastScene
from tools.sim.shading import LightingConfig

DATASET = "datasets/pool"

# Poses (x, y, heading) from which several tags closer than 2 m are in view.
POSES = [(1.0, 0.1, math.pi + 0.1), (0.8, -0.6, math.pi - 0.35), (1.1, 1.5, 0.5 * math.pi)]


@pytest.fixture(scope="module")
def world() -> WorldConfig:
    return load_world(f"{DATASET}/world.yaml")


@pytest.fixture(scope="module")
def camera() -> CameraModel:
    return CameraModel(load_camera_info(f"{DATASET}/camera.yaml"))


@pytest.fixture(scope="module")
def rig() -> RigConfig:
    return load_rig(f"{DATASET}/boat.yaml")


@pytest.fixture(scope="module")
def realistic(world: WorldConfig, camera: CameraModel, rig: RigConfig) -> Renderer:
    return Renderer(world, camera, rig.T_base_cam, seed=3)


@pytest.fixture(scope="module")
def clean(world: WorldConfig, camera: CameraModel, rig: RigConfig) -> Renderer:
    # No noise, blur, shadows or gradient, and a linear tone curve: what is left of a
    # corner error is geometry.
    photometric = PhotometricConfig(
        exposure_time_s=0.0, exposure_drift=0.0, exposure_step_rate_hz=0.0, full_well_e=1e12,
        read_noise_e=0.0, vignetting=0.0, optical_blur_px=0.0, shadow_fraction=0.0,
        tone_gamma=1.0)
    return Renderer(world, camera, rig.T_base_cam, seed=3, photometric=photometric,
                    lighting=LightingConfig(gradient_per_m=0.0))


def _detect(image: np.ndarray) -> dict[int, np.ndarray]:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 3
    params.cornerRefinementMinAccuracy = 0.01
    detector = cv2.aruco.ArucoDetector(aruco_dictionary("tag36h11"), params)
    corners, ids, _ = detector.detectMarkers(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    if ids is None:
        return {}
    return {int(i): to_official_corners(c.reshape(4, 2)) for c, i in zip(corners, ids.ravel())}


def test_pixel_rays_round_trip_through_the_lens_beyond_90_degrees(camera: CameraModel) -> None:
    field = lens_field(camera, math.radians(100.0))
    pixels = pixel_grid(*camera.size).reshape(-1, 2)[::97].astype(np.float64)
    pixels = np.vstack([pixels, [[0.0, 0.0], [1279.0, 719.0], [639.5, 359.5]]])
    rays, valid = unproject_pixels(camera, pixels, field)
    assert np.any(rays[valid, 2] < 0.0), "the image corners lie beyond 90 deg off-axis"
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
    back = project_rays(camera, rays[valid])
    np.testing.assert_allclose(back, pixels[valid], atol=1e-6)


def test_pixel_rays_agree_with_the_camera_model_in_front_of_the_lens(
        camera: CameraModel) -> None:
    field = lens_field(camera, math.radians(80.0))
    pixels = pixel_grid(*camera.size).reshape(-1, 2)[::131].astype(np.float64)
    rays, valid = unproject_pixels(camera, pixels, field)
    np.testing.assert_allclose(camera.project(rays[valid]), pixels[valid], atol=1e-6)
    np.testing.assert_allclose(project_rays(camera, rays[valid]),
                               camera.project(rays[valid]), atol=1e-6)


def test_pixels_beyond_the_lens_field_are_black(realistic: Renderer) -> None:
    image = realistic.render(pose2d_to_pose3(1.0, 0.0, math.pi), 0)
    assert image.shape == (720, 1280, 3) and image.dtype == np.uint8
    # Only read noise is left there (amplified by the tone curve near black).
    for v, u in ((0, 0), (0, 1260), (700, 0), (700, 1260)):
        assert image[v: v + 20, u: u + 20].mean() < 12, "corners are outside the 160 deg field"
    assert image[360, 640].max() > 20


def test_pnp_on_detected_rendered_tags_recovers_the_true_camera_pose(
        realistic: Renderer, world: WorldConfig, camera: CameraModel, rig: RigConfig) -> None:
    errors_m = []
    for i, (x, y, heading) in enumerate(POSES):
        T_map_base = pose2d_to_pose3(x, y, heading)
        # What an estimator sees: noise, blur, shadows, exposure, and the bag's JPEG.
        image = decode_jpeg(encode_jpeg(realistic.render(T_map_base, i * 66_666_667, 0.2), 85))
        truth = {t.tag_id: t for t in realistic.visible_tags(T_map_base)}
        observations: list[TagObservation] = []
        for tag_id, corners in _detect(image).items():
            if tag_id in truth and truth[tag_id].distance_m < 2.0:
                observation = observe_tag(0, tag_id, corners, world.tags.tags[tag_id].size_m,
                                          camera)
                if observation is not None:
                    observations.append(observation)
        assert len(observations) >= 2, f"pose {i}: too few tags detected"
        solved = solve_multi_tag_pnp(observations, world.tags, camera)
        assert solved is not None
        T_map_cam = T_map_base.compose(rig.T_base_cam)
        errors_m.append(float(np.linalg.norm(solved[0].translation() - T_map_cam.translation())))
        rotation_deg = math.degrees(np.linalg.norm(
            T_map_cam.rotation().localCoordinates(solved[0].rotation())))
        assert rotation_deg < 1.0
    assert max(errors_m) < 0.02
    assert float(np.median(errors_m)) < 0.01


def _edge_offsets_px(renderer: Renderer, T_map_base: Pose3, gray: np.ndarray,
                     max_distance_m: float) -> list[float]:
    # Walk across each black-square edge of every visible tag, from half a cell inside
    # (black border) to half a cell outside (white quiet zone), find where the linear
    # intensity crosses 50 %, and return its signed distance (px, outward) from where
    # the truth projects that edge point. No corner detector involved.
    T_cam_map = T_map_base.compose(renderer.T_base_cam).inverse()
    image = gray.astype(np.float32)
    offsets = []
    for truth in renderer.visible_tags(T_map_base):
        if truth.distance_m > max_distance_m:
            continue
        spec = renderer.world.tags.tags[truth.tag_id]
        corners = tag_corners_in_tag_frame(spec.size_m)
        cell = spec.size_m / 8.0
        for k in range(4):
            start, end = corners[k], corners[(k + 1) % 4]
            outward = 0.5 * (start + end)
            outward /= np.linalg.norm(outward)
            for s in np.linspace(0.2, 0.8, 13):
                on_edge = start + s * (end - start)
                half_cell = 0.5 * cell * outward
                points_tag = [on_edge - half_cell, on_edge, on_edge + half_cell]
                points_cam = np.array([T_cam_map.transformFrom(spec.T_map_tag.transformFrom(p))
                                       for p in points_tag])
                inner, edge, outer = project_rays(renderer.camera, points_cam)
                steps = np.linspace(0.0, 1.0, 81)
                line = inner[None, :] + steps[:, None] * (outer - inner)[None, :]
                profile = cv2.remap(image, line[:, 0:1].astype(np.float32),
                                    line[:, 1:2].astype(np.float32), cv2.INTER_LINEAR).ravel()
                black, white = profile[:8].mean(), profile[-8:].mean()
                level = (profile - black) / (white - black)
                j = int(np.argmax(level >= 0.5))
                t = steps[j - 1] + (0.5 - level[j - 1]) / (level[j] - level[j - 1]) * (
                    steps[j] - steps[j - 1])
                crossing = inner + t * (outer - inner)
                direction = (outer - inner) / np.linalg.norm(outer - inner)
                offsets.append(float((crossing - edge) @ direction))
    return offsets


def test_true_tag_edges_lie_on_the_rendered_edges_without_a_half_pixel_offset(
        clean: Renderer) -> None:
    offsets: list[float] = []
    for i, (x, y, heading) in enumerate(POSES):
        T_map_base = pose2d_to_pose3(x, y, heading)
        gray = cv2.cvtColor(clean.render(T_map_base, i), cv2.COLOR_BGR2GRAY)
        offsets += _edge_offsets_px(clean, T_map_base, gray, max_distance_m=2.0)
    assert len(offsets) > 300
    error = np.abs(np.asarray(offsets))
    # A convention slip (pixel centre vs corner) would show as a 0.5 px offset.
    # 4x4 multi-jittered coverage resolves 1/16 px; the 8-bit image and the bilinear
    # profile add a few hundredths.
    assert float(np.median(error)) < 0.1
    assert float(np.percentile(error, 99)) < 0.3
    assert abs(float(np.mean(offsets))) < 0.03


def test_true_corner_pixels_match_detected_corners(clean: Renderer) -> None:
    # OpenCV's corner windows on the black square: coarse (they drift on small tags),
    # but a frame or corner-order mistake would put them many pixels off.
    errors = []
    for i, (x, y, heading) in enumerate(POSES):
        T_map_base = pose2d_to_pose3(x, y, heading)
        truth = {t.tag_id: t for t in clean.visible_tags(T_map_base)}
        for tag_id, corners in _detect(clean.render(T_map_base, i)).items():
            if tag_id in truth and truth[tag_id].distance_m < 2.0:
                errors.append(np.linalg.norm(corners - truth[tag_id].corners_px, axis=1))
    assert len(errors) >= 8
    assert float(np.median(np.concatenate(errors))) < 0.5
    assert float(np.max(np.concatenate(errors))) < 2.5


def test_a_tag_behind_the_dock_is_not_in_the_visible_set(
        realistic: Renderer, camera: CameraModel, rig: RigConfig) -> None:
    # Tag 3 faces -y from the inside of the +y finger; from out in the pool on the -y
    # side the -y dock block stands between it and the camera.
    T_map_base = pose2d_to_pose3(0.3, -2.0, math.radians(110.0))
    spec = realistic.world.tags.tags[3]
    T_cam_map = T_map_base.compose(rig.T_base_cam).inverse()
    corners_cam = np.array([T_cam_map.transformFrom(p) for p in spec.corners_map()])
    pixels = project_rays(camera, corners_cam)
    width, height = camera.size
    assert np.all(corners_cam[:, 2] > 0)
    assert np.all((pixels >= 0) & (pixels <= [width - 1, height - 1])), "tag 3 is in the image"
    to_camera = np.asarray(T_map_base.compose(rig.T_base_cam).translation()) - np.asarray(
        spec.T_map_tag.translation())
    assert np.asarray(spec.T_map_tag.rotation().matrix())[:, 2] @ to_camera > 0, "and faces it"
    visible = {t.tag_id for t in realistic.visible_tags(T_map_base)}
    assert 3 not in visible
    assert visible, "other tags are still seen from there"


def test_frames_are_deterministic_per_seed_and_independent_of_render_order(
        world: WorldConfig, camera: CameraModel, rig: RigConfig) -> None:
    small = camera.scaled(320, 180)
    T_map_base = pose2d_to_pose3(1.0, 0.2, math.pi)
    first = Renderer(world, small, rig.T_base_cam, seed=11)
    second = Renderer(world, small, rig.T_base_cam, seed=11)
    other = Renderer(world, small, rig.T_base_cam, seed=12)
    frame_a = first.render(T_map_base, 5_000_000_000, 0.5)
    second.render(T_map_base, 1_000_000_000)  # an earlier frame first must not matter
    assert np.array_equal(frame_a, second.render(T_map_base, 5_000_000_000, 0.5))
    assert not np.array_equal(frame_a, other.render(T_map_base, 5_000_000_000, 0.5))
    assert not np.array_equal(frame_a, first.render(T_map_base, 5_066_666_667, 0.5))
    single = Renderer(world, small, rig.T_base_cam, seed=11, threads=1)
    assert np.array_equal(frame_a, single.render(T_map_base, 5_000_000_000, 0.5))


def test_renderer_rejects_a_non_positive_exposure(realistic: Renderer) -> None:
    with pytest.raises(ToolError):
        realistic.render(pose2d_to_pose3(1.0, 0.0, math.pi), 0, exposure=0.0)


def test_open_water_shortcut_agrees_with_the_ray_caster(
        world: WorldConfig, camera: CameraModel, rig: RigConfig) -> None:
    renderer = Renderer(world, camera.scaled(320, 180), rig.T_base_cam, seed=0)
    scene = renderer.scene
    assert scene.mesh.open_water is not None
    full = RaycastScene(dataclasses.replace(scene.mesh, open_water=None))
    for x, y, heading in [*POSES, (0.3, -2.0, math.radians(110.0)), (0.1, 0.0, 0.0)]:
        T_map_cam = pose2d_to_pose3(x, y, heading, z_m=0.02).compose(rig.T_base_cam)
        R = np.asarray(T_map_cam.rotation().matrix(), dtype=np.float32)
        origin = np.asarray(T_map_cam.translation(), dtype=np.float32)
        dirs = rotate(R, renderer.pixels.rays_cam)
        fast, slow = scene.cast(origin, dirs), full.cast(origin, dirs)
        np.testing.assert_array_equal(fast.material, slow.material)
        np.testing.assert_array_equal(fast.tag_index, slow.tag_index)
        finite = np.isfinite(slow.t_m)
        np.testing.assert_array_equal(np.isfinite(fast.t_m), finite)
        np.testing.assert_allclose(fast.t_m[finite], slow.t_m[finite], rtol=1e-4, atol=1e-5)
        # Faces are lit alike from both sides, so a normal may differ in sign only.
        hit = slow.material != Material.NONE
        np.testing.assert_allclose(np.abs(fast.normal_map[:, hit]), np.abs(slow.normal_map[:, hit]),
                                   atol=1e-5)
