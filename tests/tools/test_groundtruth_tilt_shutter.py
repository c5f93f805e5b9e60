"""`berth groundtruth` under a tilted drone camera and a rolling shutter (issue 15)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from planning.world import WorldConfig, default_dataset_dir, load_world
from tools.groundtruth import (
    BoatMarkers,
    DropReason,
    GroundtruthSettings,
    References,
    extract_groundtruth,
    load_markers,
    measure_frame,
    reference_geometry,
)
from tools.groundtruth.markers import BoatFix
from tools.groundtruth.plane import MappingModel, project
from tools.groundtruth.references import ReferenceFit
from tools.groundtruth.shutter import FrameRecord, ShutterAligner, row_time_s
from tools.sim.overhead import (
    OverheadSettings,
    circle_position_map,
    drone_views,
    markers_visible,
    overhead_camera_info,
    render_overhead,
)

SMALL = OverheadSettings(width_px=640, height_px=360, metres_per_px=0.0084)
TILTED = dataclasses.replace(SMALL, tilt_pitch_deg=8.0, tilt_roll_deg=6.0, marker_height_m=0.1)
# Development poses (none of them under the roof); every seed here is a development seed.
POSES = [(1.2, -0.6, 0.7), (0.9, 1.4, -2.0), (1.6, 0.3, 2.9), (0.5, -1.6, 1.4)]


@pytest.fixture(scope="module")
def scene() -> tuple[WorldConfig, References, BoatMarkers]:
    dataset = default_dataset_dir()
    world = load_world(dataset / "world.yaml")
    markers = load_markers(dataset / "boat.yaml")
    deck = [dataclasses.replace(m, height_m=TILTED.marker_height_m)
            for m in (markers.stern, markers.bow)]
    return (world, reference_geometry(world, circle_position_map(world)),
            BoatMarkers(stern=deck[0], bow=deck[1]))


def _tilted_errors(scene: tuple[WorldConfig, References, BoatMarkers],
                   settings: GroundtruthSettings, with_camera: bool
                   ) -> list[float | DropReason]:
    """Return each pose's position error (m) measured in a tilted frame, or why dropped."""
    world, refs, markers = scene
    K = overhead_camera_info(TILTED).K if with_camera else None
    out: list[float | DropReason] = []
    for i, pose in enumerate(POSES):
        view = drone_views(np.array([0, int((i + 1) * 1.3e9)]), world, TILTED,
                           np.random.default_rng(20 + i))[1]
        frame = render_overhead(view, world, pose, 0.48, 0.26, TILTED,
                                np.random.default_rng(30 + i))
        fit, boat = measure_frame(frame, refs, markers, settings, None, None, K)
        if isinstance(fit, DropReason):
            out.append(fit)
        elif not isinstance(boat, BoatFix):
            out.append(boat if boat is not None else DropReason.NO_POOL)
        else:
            out.append(math.hypot(boat.x_m - pose[0], boat.y_m - pose[1]))
    return out


def test_a_tilted_view_is_measured_through_the_homography_and_the_camera_pose(
        scene: tuple[WorldConfig, References, BoatMarkers]) -> None:
    errors = _tilted_errors(scene, GroundtruthSettings(), with_camera=True)
    # 8.4 mm pixels at 10 deg of tilt, markers 0.1 m up: every frame within a pixel, the
    # median within half. Planted: the similarity forced drops every frame
    # (reference_edges); the camera withheld (markers mapped as if on the water) leaves
    # 15-30 mm of parallax.
    assert all(isinstance(e, float) and e < 0.007 for e in errors), errors
    assert float(np.median([e for e in errors if isinstance(e, float)])) < 0.0042


def test_the_nadir_similarity_cannot_follow_a_tilted_view(
        scene: tuple[WorldConfig, References, BoatMarkers]) -> None:
    errors = _tilted_errors(scene, GroundtruthSettings(mapping=MappingModel.SIMILARITY),
                            with_camera=True)
    # Dropped, never guessed: the edges do not lie where a similarity puts them.
    assert all(isinstance(e, DropReason) or e > 0.01 for e in errors), errors


def test_without_the_camera_the_markers_parallax_is_left_in(
        scene: tuple[WorldConfig, References, BoatMarkers]) -> None:
    errors = _tilted_errors(scene, GroundtruthSettings(), with_camera=False)
    # The references fit as well; only the markers' height is not undone (cm, not mm).
    assert all(isinstance(e, float) for e in errors), errors
    assert float(np.median([e for e in errors if isinstance(e, float)])) > 0.01


def test_auto_keeps_the_similarity_for_a_nadir_view(
        scene: tuple[WorldConfig, References, BoatMarkers]) -> None:
    world, refs, markers = scene
    view = drone_views(np.array([0, 2_000_000_000]), world, SMALL,
                       np.random.default_rng(8))[1]
    frame = render_overhead(view, world, POSES[0], 0.48, 0.26, SMALL, np.random.default_rng(9))
    fits = {model: measure_frame(frame, refs, markers, GroundtruthSettings(mapping=model),
                                 None)[0] for model in MappingModel}
    auto, similarity = fits[MappingModel.AUTO], fits[MappingModel.SIMILARITY]
    homography = fits[MappingModel.HOMOGRAPHY]
    assert isinstance(auto, ReferenceFit) and isinstance(similarity, ReferenceFit)
    assert isinstance(homography, ReferenceFit)
    # Planted (similarity_tolerance_px = 0): auto takes the homography.
    assert np.all(auto.H_px_map[2, :2] == 0.0)
    assert np.abs(homography.H_px_map[2, :2]).max() > 0.0
    corners = refs.corners_m
    np.testing.assert_allclose(project(auto.H_px_map, corners),
                               project(similarity.H_px_map, corners), atol=0.05)


def test_the_roof_hides_the_markers_in_the_renderers_truth() -> None:
    world = load_world(default_dataset_dir() / "world.yaml")
    view = drone_views(np.array([0, 1_000_000_000]), world, TILTED,
                       np.random.default_rng(3))[1]
    roofed = dataclasses.replace(TILTED, dock_roof=True)
    docked = np.array([-0.25, 0.0, math.pi])
    assert markers_visible(view, world, docked, 0.48, 0.26, TILTED)
    assert not markers_visible(view, world, docked, 0.48, 0.26, roofed)
    assert markers_visible(view, world, np.array(POSES[0]), 0.48, 0.26, roofed)


# Rolling shutter: a boat turning and moving at constant rates, seen row by row.
READOUT_S = 0.03
ROWS = 360


def _marker_positions(markers: BoatMarkers, pose: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    R = np.array([[c, -s], [s, c]])
    return np.vstack([R @ m.position_base_m + pose[:2] for m in (markers.stern, markers.bow)])


def _pose_at(t_s: float) -> np.ndarray:
    return np.array([0.5 + 0.6 * t_s, -0.4 + 0.3 * t_s, 0.2 + 0.8 * t_s])


def _records(markers: BoatMarkers, rows_px: tuple[float, float], per_row: bool
             ) -> list[FrameRecord]:
    """Frames at 30 Hz whose markers sit where the boat was at their rows' times."""
    fit = ReferenceFit(np.eye(3), 0.1, 100, np.zeros(2))
    out = []
    for k in range(5):
        t = k / 30.0
        seen = [_marker_positions(markers, _pose_at(row_time_s(t, row, ROWS, READOUT_S)))[i]
                for i, row in enumerate(rows_px)]
        fix = BoatFix(0.0, 0.0, 0.0, np.array([100.0, rows_px[0]]),
                      np.array([140.0, rows_px[1] if per_row else rows_px[0]]), 1.0,
                      seen[0], seen[1])
        out.append(FrameRecord(k, t, t, fit, fix))
    return out


@pytest.mark.parametrize("rows_px", [(40.0, 320.0), (300.0, 10.0)])
def test_rolling_shutter_markers_are_brought_to_the_middle_rows_time(
        scene: tuple[WorldConfig, References, BoatMarkers], rows_px: tuple[float, float]
        ) -> None:
    markers = scene[2]
    aligner = ShutterAligner(READOUT_S, ROWS, markers)
    done = [r for record in _records(markers, rows_px, True) for r in aligner.push(record)]
    done += aligner.flush()
    assert [r.index for r in done] == list(range(5))
    for record in done:
        assert isinstance(record.boat, BoatFix)
        middle_s = record.frame_time_s + READOUT_S * 0.5 * (ROWS - 1) / ROWS
        assert record.time_s == pytest.approx(middle_s)
        truth = _pose_at(middle_s)
        # Constant rates: exact (the turn too, as each marker is carried on its own).
        assert math.hypot(record.boat.x_m - truth[0], record.boat.y_m - truth[1]) < 2e-4
        assert abs(record.boat.heading_rad - truth[2]) < math.radians(0.05)


def test_a_lone_rolling_shutter_frame_is_dropped_not_guessed(
        scene: tuple[WorldConfig, References, BoatMarkers]) -> None:
    markers = scene[2]
    aligner = ShutterAligner(READOUT_S, ROWS, markers)
    records = _records(markers, (40.0, 320.0), True)
    lonely = [records[0], dataclasses.replace(records[1], boat=DropReason.BOW_MARKER)]
    done = [r for record in lonely for r in aligner.push(record)] + aligner.flush()
    assert [r.boat for r in done] == [DropReason.SHUTTER_MOTION, DropReason.BOW_MARKER]


@pytest.fixture(scope="module")
def shutter_clip(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    """A 1 s 640x360 clip of the boat crossing and turning, read out over 30 ms."""
    world = load_world(default_dataset_dir() / "world.yaml")
    settings = dataclasses.replace(SMALL, readout_s=READOUT_S)
    stamps_ns = np.arange(31) * round(1e9 / 30)
    views = drone_views(stamps_ns, world, settings, np.random.default_rng(12))
    noise = np.random.default_rng(13)

    def pose(t_s: float) -> np.ndarray:
        # 1 m/s across the image rows and 40 deg/s: a shear of 7 mm over the readout.
        return np.array([1.6 - 1.0 * t_s, 0.2 * t_s, 1.0 + math.radians(40.0) * t_s])

    path = tmp_path_factory.mktemp("shutter") / "clip.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), 30.0,
                             (settings.width_px, settings.height_px))
    for view in views:
        t = view.stamp_ns * 1e-9
        poses = np.array([pose(t + dt) for dt in np.linspace(0.0, READOUT_S, 7)])
        writer.write(render_overhead(view, world, poses, 0.48, 0.26, settings, noise))
    writer.release()
    truth = np.array([pose(t) for t in np.arange(0.0, 1.2, 0.001)])
    return path, truth


def _clip_errors_mm(clip: tuple[Path, np.ndarray], out: Path, readout_s: float
                    ) -> tuple[float, float]:
    path, truth = clip
    dataset = default_dataset_dir()
    world = load_world(dataset / "world.yaml")
    refs = reference_geometry(world, circle_position_map(world))
    result = extract_groundtruth(path, out, refs, load_markers(dataset / "boat.yaml"),
                                 readout_s=readout_s, preview=False)
    poses = result.poses
    keep = poses.measured
    assert np.count_nonzero(keep) >= 25
    t = poses.video_time_s[keep]
    grid = np.arange(len(truth)) * 0.001
    x, y = np.interp(t, grid, truth[:, 0]), np.interp(t, grid, truth[:, 1])
    heading = np.interp(t, grid, truth[:, 2])
    error_mm = 1000.0 * np.hypot(poses.x_m[keep] - x, poses.y_m[keep] - y)
    heading_deg = np.degrees(np.abs(np.angle(np.exp(1j * (poses.heading_rad[keep] - heading)))))
    return float(np.median(error_mm)), float(np.median(heading_deg))


def test_a_rolling_shutter_clip_is_unsheared_by_the_row_stamps(
        shutter_clip: tuple[Path, np.ndarray], tmp_path: Path) -> None:
    corrected = _clip_errors_mm(shutter_clip, tmp_path / "rs", READOUT_S)
    ignored = _clip_errors_mm(shutter_clip, tmp_path / "global", 0.0)
    # 1 m/s: read as a global shutter the pose is ~15 ms late (~15 mm); corrected, a
    # third of an 8.4 mm pixel. Planted: every marker stamped at the frame's time (the
    # per-row stamp dropped) gives ~15 mm again.
    assert corrected[0] < 3.5, corrected
    assert ignored[0] > 8.0, ignored


def test_the_sims_camera_yaml_and_boat_yaml_tell_the_extractor_what_was_drawn(
        tmp_path: Path) -> None:
    from tags.camera_yaml import load_camera_info
    from tools.groundtruth.config import load_readout_s
    from tools.sim.overhead_files import write_overhead_sidecars

    boat = tmp_path / "boat.yaml"
    boat.write_text((default_dataset_dir() / "boat.yaml").read_text())
    settings = dataclasses.replace(TILTED, readout_s=READOUT_S)
    write_overhead_sidecars(tmp_path / "overhead_camera.yaml", boat, settings)
    camera = load_camera_info(tmp_path / "overhead_camera.yaml")
    # f = altitude / ground sampling: the nadir view's 8.4 mm pixels at 8 m.
    assert camera.K[0, 0] == pytest.approx(8.0 / 0.0084)
    assert (camera.width, camera.height) == (640, 360)
    assert load_readout_s(tmp_path / "overhead_camera.yaml") == pytest.approx(READOUT_S)
    markers = load_markers(boat)
    assert markers.stern.height_m == markers.bow.height_m == pytest.approx(0.1)
    assert load_markers(default_dataset_dir() / "boat.yaml").bow.height_m == 0.0
