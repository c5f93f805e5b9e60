"""ar_track_alvar emulation: noise, and flips that are the mirrored IPPE branch."""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import gtsam
import numpy as np
import pytest

from planning.world import WorldConfig, default_dataset_dir, load_world
from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tags.frames import pose2d_to_pose3, tag_corners_in_tag_frame
from tags.pose import solve_multi_tag_pnp, solve_tag_ippe
from tags.rig import RigConfig, load_rig
from tags.types import TagDetections
from tools.replay.precomputed import observations_from_detections
from tools.sim.alvar import (
    BUNDLE_MIN_JUMP_M,
    AlvarMode,
    AlvarNoise,
    AlvarReport,
    mirrored_pose,
    simulate_alvar,
    visible_tags,
)
from tools.sim.flip_regions import FlipRegion, make_bundle_flip_regions, make_flip_regions

DATASET = default_dataset_dir()


@pytest.fixture(scope="module")
def setup() -> tuple:
    world = load_world(DATASET / "world.yaml")
    camera = CameraModel(load_camera_info(DATASET / "camera.yaml"))
    rig = load_rig(DATASET / "boat.yaml")
    return world, camera, rig


def test_flipped_reports_are_the_mirrored_ippe_branch_with_tens_of_centimetres_of_error(
        setup: tuple) -> None:
    world, camera, rig = setup
    # Approaching the dock 1.3 m out and a little off the centre line, as in Figure 19.
    T_map_cam = pose2d_to_pose3(1.3, 0.3, math.pi).compose(rig.T_base_cam)
    rear = min(world.tags, key=lambda s: float(np.hypot(*(np.asarray(
        s.T_map_tag.translation())[:2] - [world.dock.back_x_m, 0.0]))))
    region = FlipRegion(rear.tag_id, 0.0, 5.0, -math.pi, math.pi, 2.0)
    quiet = AlvarNoise(near_std_m=1e-9, far_std_m=1e-9, near_rot_std_rad=1e-9,
                       far_rot_std_rad=1e-9)
    reports, events = simulate_alvar([0, 200_000_000], [T_map_cam, T_map_cam], world, camera,
                                     [region], quiet, np.random.default_rng(0))
    assert len(events) == 2 and all(e.tag_id == rear.tag_id for e in events)
    reported = next(d for d in reports[0].detections if d.tag_id == rear.tag_id)
    # The report is the IPPE solution that is not the truth, on the true corners.
    true_T = T_map_cam.inverse().compose(rear.T_map_tag)
    corners = camera.project(np.array([true_T.transformFrom(p)
                                       for p in tag_corners_in_tag_frame(rear.size_m)]))
    branches = solve_tag_ippe(corners, rear.size_m, camera)
    assert len(branches) == 2
    distances = [np.linalg.norm(gtsam.Rot3.Logmap(
        b.T_cam_tag.rotation().between(true_T.rotation()))) for b in branches]
    mirrored = branches[int(np.argmax(distances))].T_cam_tag
    assert reported.T_cam_tag.equals(mirrored, 1e-6)
    # The camera this tag implies has moved by tens of centimetres, rotated about the tag.
    implied = rear.T_map_tag.compose(reported.T_cam_tag.inverse())
    error_m = float(np.linalg.norm(implied.translation() - T_map_cam.translation()))
    assert 0.1 < error_m < 2.0
    assert events[0].camera_error_m == pytest.approx(error_m, abs=1e-6)
    range_true = np.linalg.norm(true_T.translation())
    range_implied = np.linalg.norm(implied.translation() - rear.T_map_tag.translation())
    assert range_implied == pytest.approx(range_true, rel=0.02)
    # Other tags are reported unflipped.
    others = [d for d in reports[0].detections if d.tag_id != rear.tag_id]
    assert others and all(
        d.T_cam_tag.equals(T_map_cam.inverse().compose(world.tags.tags[d.tag_id].T_map_tag),
                           1e-6) for d in others)


def test_mirrored_pose_of_a_frontal_tag_barely_differs_from_the_truth(setup: tuple) -> None:
    world, camera, _ = setup
    spec = world.tags.tags[0]
    # The camera 1.5 m straight in front of the tag, looking at it.
    T_cam_tag = gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, 1.5]))
    mirrored = mirrored_pose(T_cam_tag, spec, camera)
    if mirrored is not None:
        assert np.linalg.norm(mirrored.translation() - T_cam_tag.translation()) < 0.02


def test_flips_last_seconds_and_recur_at_the_same_place(setup: tuple) -> None:
    world, camera, rig = setup
    regions = make_flip_regions(world, np.random.default_rng(4))
    rear_region = regions[0]
    centre = 0.5 * (rear_region.range_min_m + rear_region.range_max_m)
    # Drive straight at the dock along y = 0.2 twice, at 0.2 m/s, sampled at 5 Hz.
    xs = np.arange(2.0, 0.6, -0.04)
    poses = [pose2d_to_pose3(float(x), 0.2, math.pi).compose(rig.T_base_cam) for x in xs]
    stamps = [int(i * 200_000_000) for i in range(len(xs))]
    first = simulate_alvar(stamps, poses, world, camera, regions, AlvarNoise(),
                           np.random.default_rng(1))[1]
    second = simulate_alvar(stamps, poses, world, camera, regions, AlvarNoise(),
                            np.random.default_rng(2))[1]
    rear_flips = [e for e in first if e.region_index == 0]
    assert len(rear_flips) >= 5  # >= 1 s of 5 Hz reports
    assert [(e.stamp_ns, e.tag_id) for e in first] == [(e.stamp_ns, e.tag_id) for e in second]
    assert 0.6 < centre < 1.8


def test_the_same_seed_and_world_give_the_same_flip_regions(setup: tuple) -> None:
    world = setup[0]
    first = make_flip_regions(world, np.random.default_rng(9))
    assert first == make_flip_regions(world, np.random.default_rng(9))
    assert first != make_flip_regions(world, np.random.default_rng(10))


def test_alvar_noise_grows_from_half_a_centimetre_to_three_with_distance(
        setup: tuple) -> None:
    world, camera, rig = setup
    noise = AlvarNoise()
    assert noise.stds(0.2)[0] == pytest.approx(0.005)
    assert noise.stds(3.5)[0] == pytest.approx(0.03)
    T_map_cam = pose2d_to_pose3(1.0, -0.4, math.pi - 0.2).compose(rig.T_base_cam)
    seen = visible_tags(T_map_cam, world, camera, noise)
    assert len(seen) >= 2
    reports, _ = simulate_alvar(list(range(0, 400 * 200_000_000, 200_000_000)),
                                [T_map_cam] * 400, world, camera, [], noise,
                                np.random.default_rng(3))
    for spec, true_T in seen:
        t = np.array([next(d for d in r.detections if d.tag_id == spec.tag_id)
                      .T_cam_tag.translation() for r in reports])
        std = float(np.std(t - true_T.translation()))
        assert std == pytest.approx(noise.stds(float(np.linalg.norm(true_T.translation())))[0],
                                    rel=0.15)


def _approach(rig: RigConfig, y_m: float = 0.3) -> tuple[list[int], list[gtsam.Pose3]]:
    """Camera poses of a boat heading straight at the dock along y, 0.2 m/s, 5 Hz."""
    xs = np.arange(2.0, 0.5, -0.04)
    poses = [pose2d_to_pose3(float(x), y_m, math.pi).compose(rig.T_base_cam) for x in xs]
    return [int(i * 200_000_000) for i in range(len(xs))], poses


def _pnp_errors_m(reports: list[AlvarReport], poses: list[gtsam.Pose3], world: WorldConfig,
                  camera: CameraModel) -> list[float]:
    """Per report, the camera-position error of a multi-tag PnP on the reported poses."""
    errors = []
    for report, T_map_cam in zip(reports, poses):
        observations = observations_from_detections(
            TagDetections(report.stamp_ns, poses=report.detections), world.tags, camera,
            Counter())
        solved = solve_multi_tag_pnp(observations, world.tags, camera)
        assert solved is not None
        errors.append(float(np.linalg.norm(solved[0].translation() - T_map_cam.translation())))
    return errors


def test_in_bundle_mode_a_flip_moves_the_multi_tag_solution_by_tens_of_centimetres(
        setup: tuple) -> None:
    world, camera, rig = setup
    stamps, poses = _approach(rig)
    rear = min(world.tags, key=lambda s: float(np.hypot(*(np.asarray(
        s.T_map_tag.translation())[:2] - [world.dock.back_x_m, 0.0]))))
    region = FlipRegion(rear.tag_id, 1.0, 1.5, -math.pi, math.pi, 1.0)
    reports, events = simulate_alvar(stamps, poses, world, camera, [region], AlvarNoise(),
                                     np.random.default_rng(5), mode=AlvarMode.BUNDLE)
    flipped = {e.stamp_ns for e in events}
    # Every tag of a jumped report is a wrong sighting; the reference's row comes first.
    first = {}
    for e in events:
        first.setdefault(e.stamp_ns, e.tag_id)
    assert len(flipped) >= 5 and set(first.values()) == {rear.tag_id}
    assert len(events) > len(flipped)
    errors = _pnp_errors_m(reports, poses, world, camera)
    during = [err for r, err in zip(reports, errors) if r.stamp_ns in flipped]
    outside = [err for r, err in zip(reports, errors) if r.stamp_ns not in flipped]
    # Several tags are reported while jumped, and they all agree with the wrong camera.
    assert all(len(r.detections) >= 2 for r in reports if r.stamp_ns in flipped)
    assert min(during) >= 0.1
    # Outside flips the bundle's camera is right to its 0.5-3 cm noise.
    assert outside and float(np.sqrt(np.mean(np.square(outside)))) <= 0.03
    assert max(outside) < 0.06
    for event, err in zip(events, during):
        assert err == pytest.approx(event.camera_error_m, abs=0.05)


def test_in_bundle_mode_all_tags_imply_the_same_jumped_camera(setup: tuple) -> None:
    world, camera, rig = setup
    stamps, poses = _approach(rig)
    region = FlipRegion(0, 1.0, 1.5, -math.pi, math.pi, 1.0)
    quiet = AlvarNoise(near_std_m=1e-9, far_std_m=1e-9, near_rot_std_rad=1e-9,
                       far_rot_std_rad=1e-9)
    reports, events = simulate_alvar(stamps, poses, world, camera, [region], quiet,
                                     np.random.default_rng(0), mode=AlvarMode.BUNDLE)
    report = next(r for r in reports if r.stamp_ns == events[0].stamp_ns)
    implied = [world.tags.tags[d.tag_id].T_map_tag.compose(d.T_cam_tag.inverse())
               for d in report.detections]
    assert len(implied) >= 2
    for T_map_cam in implied[1:]:
        assert T_map_cam.equals(implied[0], 1e-6)
    truth = poses[stamps.index(report.stamp_ns)]
    jump_m = float(np.linalg.norm(implied[0].translation() - truth.translation()))
    assert jump_m >= BUNDLE_MIN_JUMP_M
    assert jump_m == pytest.approx(events[0].camera_error_m, abs=1e-6)


def test_independent_mode_is_the_default_and_a_multi_tag_solve_outvotes_its_flips(
        setup: tuple) -> None:
    world, camera, rig = setup
    stamps, poses = _approach(rig)
    region = FlipRegion(0, 1.0, 1.5, -math.pi, math.pi, 1.0)
    reports, events = simulate_alvar(stamps, poses, world, camera, [region], AlvarNoise(),
                                     np.random.default_rng(5))
    assert events
    # Only the rotation noise of single markers is left (a few cm), no flip.
    assert max(_pnp_errors_m(reports, poses, world, camera)) < 0.08


def test_bundle_flip_regions_are_drawn_per_seed_around_the_rear_tag(setup: tuple) -> None:
    world = setup[0]
    first = make_bundle_flip_regions(world, np.random.default_rng(9))
    assert first == make_bundle_flip_regions(world, np.random.default_rng(9))
    assert first != make_bundle_flip_regions(world, np.random.default_rng(10))
    assert {region.tag_id for region in first} == {0}
    assert all(region.hold_s >= 1.5 for region in first)


def test_a_bundle_mode_run_records_its_jumps_and_its_mode(tmp_path: Path) -> None:
    from tools.sim.config import SimConfig
    from tools.sim.run import run_simulation

    config = SimConfig(seed=11, duration_s=12.0, alvar=True, alvar_mode=AlvarMode.BUNDLE,
                       images=False, progress=False)
    summary = run_simulation(config, tmp_path)
    flips_csv = (tmp_path / "flips.csv").read_text()
    rows = [line for line in flips_csv.splitlines() if line[:1].isdigit()]
    assert summary.flips == len(rows) >= 5  # >= 1 s of 5 Hz jumped reports
    assert "bundle mode" in flips_csv
    assert all(0.1 <= float(row.split(",")[-1]) <= 1.0 for row in rows)
    assert json.loads((tmp_path / "sim.json").read_text())["config"]["alvar_mode"] == "bundle"
    # One row per wrong tag sighting: every tag of a jumped report, the reference first.
    by_stamp: dict[str, list[int]] = {}
    for row in rows:
        by_stamp.setdefault(row.split(",")[0], []).append(int(row.split(",")[1]))
    assert max(len(ids) for ids in by_stamp.values()) >= 3
    assert all(len(set(ids)) == len(ids) and ids[0] == 0 for ids in by_stamp.values())
