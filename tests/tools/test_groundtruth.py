"""`berth groundtruth`: truth from the simulator's overhead video against its own truth."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from planning.world import default_dataset_dir, load_world
from slam.trajectory import Trajectory, read_tum
from tags.rig import load_rig
from tools.cli.main import main as berth
from tools.groundtruth import (
    DropReason,
    GroundtruthResult,
    GroundtruthSettings,
    extract_groundtruth,
    load_circle_centre,
    load_markers,
    measure_frame,
    reference_geometry,
)
from tools.groundtruth.markers import BoatFix
from tools.groundtruth.sync import gyro_from_bag, synchronise
from tools.sim.config import SimConfig
from tools.sim.overhead import (
    OverheadSettings,
    circle_position_map,
    drone_views,
    render_overhead,
)
from tools.sim.run import run_simulation

SEED = 7  # a development seed
DURATION_S = 6.0
SETTINGS = OverheadSettings(width_px=640, height_px=360, metres_per_px=0.0084)


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("gt_sim")
    run_simulation(SimConfig(seed=SEED, duration_s=DURATION_S, images=False, overhead=True,
                             progress=False, overhead_settings=SETTINGS), out)
    return out


def _extract(sim_dir: Path, out: Path, video: Path | None = None) -> GroundtruthResult:
    world = load_world(sim_dir / "world.yaml")
    refs = reference_geometry(world, load_circle_centre(sim_dir / "world.yaml",
                                                        circle_position_map(world)))
    return extract_groundtruth(video or sim_dir / "overhead.mp4", out, refs,
                               load_markers(sim_dir / "boat.yaml"), preview=False)


@pytest.fixture(scope="module")
def extracted(sim_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> GroundtruthResult:
    return _extract(sim_dir, tmp_path_factory.mktemp("gt_out"))


def _truth_at(truth: Trajectory, stamps_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the truth's (x, y) and yaw interpolated at `stamps_ns`."""
    yaw = np.unwrap(Rotation.from_quat(truth.orientations_quat_xyzw).as_euler("xyz")[:, 2])
    xy = np.column_stack([np.interp(stamps_ns, truth.stamps_ns, truth.positions_xyz[:, i])
                          for i in range(2)])
    return xy, np.interp(stamps_ns, truth.stamps_ns, yaw)


def test_video_truth_matches_the_simulators_truth_to_a_third_of_a_pixel(
        sim_dir: Path, extracted: GroundtruthResult) -> None:
    poses = extracted.poses
    keep = poses.measured
    assert extracted.frames == round(DURATION_S * SETTINGS.fps) + 1
    assert extracted.measured >= 0.7 * extracted.frames
    truth = read_tum(sim_dir / "truth.tum")
    # The sim stamps frame k at start + k / fps: the true sync offset is the start stamp.
    stamps_ns = truth.stamps_ns[0] + np.round(poses.video_time_s[keep] * 1e9).astype(np.int64)
    xy, yaw = _truth_at(truth, stamps_ns)
    error_m = np.hypot(poses.x_m[keep] - xy[:, 0], poses.y_m[keep] - xy[:, 1])
    heading_deg = np.degrees(np.abs(np.angle(np.exp(1j * (poses.heading_rad[keep] - yaw)))))
    # 8.4 mm pixels: 1/3 px median. Planted bugs (nominal mapping of the first frame,
    # marker midpoint as base_link, roles swapped) give >= 6 mm / 180 deg.
    assert float(np.median(error_m)) < 0.0028
    assert float(np.percentile(error_m, 95)) < 0.008
    assert float(np.median(heading_deg)) < 0.5


def test_quality_csv_has_a_row_per_frame_and_names_each_drop(
        extracted: GroundtruthResult) -> None:
    lines = extracted.files["quality"].read_text().splitlines()
    assert len(lines) == 1 + extracted.frames
    rows = [line.split(",") for line in lines[1:]]
    measured = [r for r in rows if r[2] == "1"]
    assert len(measured) == extracted.measured
    assert all(float(r[4]) < 0.8 for r in measured)  # reference RMS, px
    dropped = [r[3] for r in rows if r[2] == "0"]
    assert sorted(set(dropped)) == sorted(extracted.dropped)
    assert sum(extracted.dropped.values()) == len(dropped)


def test_sync_recovers_a_known_shift_of_the_video(
        sim_dir: Path, extracted: GroundtruthResult) -> None:
    rig = load_rig(sim_dir / "boat.yaml")
    gyro = gyro_from_bag(sim_dir / "run.bag", rig.T_base_imu.rotation().matrix())
    truth_start_s = read_tum(sim_dir / "truth.tum").stamps_ns[0] * 1e-9
    poses = extracted.poses
    # Cutting the first 7 frames starts the video 7/30 s later on the bag's clock (each
    # frame is measured on its own, so the cut clip's poses are these, renumbered).
    for skip in (0, 7):
        video_time_s = poses.video_time_s[skip:] - poses.video_time_s[skip]
        sync = synchronise(video_time_s, poses.heading_rad[skip:], gyro)
        error_s = sync.offset_s - (truth_start_s + skip / SETTINGS.fps)
        assert abs(error_s) < 0.015, error_s
        assert abs(error_s) < 4.0 * sync.sigma_s  # the reported uncertainty is honest
        assert sync.sigma_s < 0.03


@pytest.fixture(scope="module")
def short_video(sim_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The first second of the overhead video, beside the run's world and boat.yaml."""
    folder = tmp_path_factory.mktemp("gt_short")
    for name in ("world.yaml", "boat.yaml"):
        (folder / name).write_text((sim_dir / name).read_text())
    video = folder / "short.mp4"
    _copy_frames(sim_dir / "overhead.mp4", video, 30)
    return video


def _copy_frames(source: Path, target: Path, count: int,
                 paint: Callable[[np.ndarray], None] | None = None) -> None:
    capture = cv2.VideoCapture(str(source))
    writer = cv2.VideoWriter(str(target), cv2.VideoWriter.fourcc(*"mp4v"), SETTINGS.fps,
                             (SETTINGS.width_px, SETTINGS.height_px))
    for _ in range(count):
        ok, frame = capture.read()
        assert ok
        if paint is not None:
            paint(frame)
        writer.write(frame)
    writer.release()


@pytest.mark.slow
def test_the_verb_writes_truth_that_evaluate_reads_and_reports_json(
        sim_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "gt"
    assert berth(["groundtruth", str(sim_dir / "overhead.mp4"), "--world",
                  str(sim_dir / "world.yaml"), "--boat", str(sim_dir / "boat.yaml"),
                  "--imu-bag", str(sim_dir / "run.bag"), "--no-preview", "--out", str(out),
                  "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == summary["measured"] + sum(summary["dropped"].values())
    assert abs(summary["sync_offset_s"] - read_tum(sim_dir / "truth.tum").stamps_s[0]) < 0.015
    assert not (out / "preview.mp4").exists()
    written = read_tum(out / "truth.tum")
    assert len(written) == summary["measured"]
    assert berth(["evaluate", str(out / "truth.tum"), "--truth", str(sim_dir / "truth.tum"),
                  "--json"]) == 0
    scores = json.loads(capsys.readouterr().out)
    assert scores["matched_poses"] >= 0.9 * summary["measured"]


def test_without_an_imu_the_offset_is_null_and_said_so(
        sim_dir: Path, short_video: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    # world.yaml and boat.yaml are found beside the video.
    assert berth(["groundtruth", str(short_video), "--out", str(tmp_path / "gt"),
                  "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 30
    assert summary["sync_offset_s"] is None and summary["sync"].startswith("none")
    assert read_tum(tmp_path / "gt" / "truth.tum").stamps_s[0] == pytest.approx(0.0)
    preview = cv2.VideoCapture(str(tmp_path / "gt" / "preview.mp4"))
    assert int(preview.get(cv2.CAP_PROP_FRAME_COUNT)) == 30
    # evaluate reads it as written; the video's clock starts at the run's first stamp.
    start_s = read_tum(sim_dir / "truth.tum").stamps_s[0]
    assert berth(["evaluate", str(tmp_path / "gt" / "truth.tum"), "--truth",
                  str(sim_dir / "truth.tum"), "--t-offset", f"{start_s:.9f}", "--json"]) == 0
    scores = json.loads(capsys.readouterr().out)
    assert scores["matched_poses"] == summary["measured"]
    assert scores["ape_translation_m"]["median"] < 0.004


def test_a_missing_video_is_one_line_error(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert berth(["groundtruth", str(tmp_path / "none.mp4"), "--out",
                  str(tmp_path / "gt")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"berth: error: {tmp_path / 'none.mp4'}: no such video"]


def test_a_video_without_markers_drops_every_frame_and_fails(
        sim_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Paint the markers out: pink and green become the hull's white.
    def paint(frame: np.ndarray) -> None:
        hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
        marker = (((hsv[..., 0] > 140) | ((hsv[..., 0] > 40) & (hsv[..., 0] < 85)))
                  & (hsv[..., 1] > 60))
        frame[marker] = (235, 235, 230)

    video = tmp_path / "plain.mp4"
    _copy_frames(sim_dir / "overhead.mp4", video, 20, paint)
    out = tmp_path / "gt"
    assert berth(["groundtruth", str(video), "--world", str(sim_dir / "world.yaml"),
                  "--boat", str(sim_dir / "boat.yaml"), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("berth: error:") and "no frame could be measured (20 dropped" in err
    assert "\n" not in err
    rows = (out / "quality.csv").read_text().splitlines()[1:]
    assert len(rows) == 20 and all(r.split(",")[2] == "0" for r in rows)
    assert not (out / "truth.tum").exists()


def test_markers_default_to_the_renderers_and_read_from_boat_yaml(tmp_path: Path) -> None:
    boat = tmp_path / "boat.yaml"
    boat.write_text("length: 0.48\nbeam: 0.26\n")
    markers = load_markers(boat)
    np.testing.assert_allclose(markers.stern.position_base_m, [-0.18, 0.0])
    np.testing.assert_allclose(markers.bow.position_base_m, [0.15, 0.0])
    boat.write_text("length: 0.48\nbeam: 0.26\noverhead_markers:\n"
                    "  bow: {colour: pink, position: [0.2, 0.01], radius: 0.02}\n")
    custom = load_markers(boat)
    assert custom.bow.colour == "pink" and custom.bow.disc
    assert math.isclose(custom.bow.area_m2, math.pi * 0.02**2)


@pytest.mark.parametrize("x_m", [0.05, -0.1, -0.25])
def test_a_boat_under_the_dock_roof_is_dropped_not_guessed(x_m: float) -> None:
    dataset = default_dataset_dir()
    world = load_world(dataset / "world.yaml")
    refs = reference_geometry(world, circle_position_map(world))
    markers = load_markers(dataset / "boat.yaml")
    view = drone_views(np.array([0, 3_000_000_000]), world, SETTINGS,
                       np.random.default_rng(5))[1]
    pose = (x_m, 0.01, math.pi - 0.02)  # entering the berth bow first
    results = {}
    for roof in (False, True):
        settings = OverheadSettings(**{**SETTINGS.__dict__, "dock_roof": roof})
        frame = render_overhead(view, world, pose, 0.48, 0.26, settings,
                                np.random.default_rng(6))
        results[roof] = measure_frame(frame, refs, markers, GroundtruthSettings(), None)
    # In the open the same pose is measured, to a few mm (so the drop below is the roof's).
    fit, boat = results[False]
    assert isinstance(boat, BoatFix)
    assert math.hypot(boat.x_m - pose[0], boat.y_m - pose[1]) < 0.005
    fit, boat = results[True]
    assert not isinstance(fit, DropReason)  # the references stay in view
    assert isinstance(boat, DropReason), boat


@pytest.mark.parametrize("blur_px", [4.0, 25.0])
def test_a_motion_blurred_frame_is_measured_unbiased_or_dropped(blur_px: float) -> None:
    dataset = default_dataset_dir()
    world = load_world(dataset / "world.yaml")
    refs = reference_geometry(world, circle_position_map(world))
    markers = load_markers(dataset / "boat.yaml")
    view = drone_views(np.array([0, 2_000_000_000]), world, SETTINGS,
                       np.random.default_rng(8))[1]
    settings = OverheadSettings(**{**SETTINGS.__dict__, "motion_blur_px": blur_px,
                                   "motion_blur_fraction": 1.0})
    pose = (1.2, -0.6, 0.7)
    frame = render_overhead(view, world, pose, 0.48, 0.26, settings, np.random.default_rng(9))
    _, boat = measure_frame(frame, refs, markers, GroundtruthSettings(), None)
    if blur_px <= 4.0:
        # A symmetric smear moves no centroid and no edge's 50 % level.
        assert isinstance(boat, BoatFix)
    if isinstance(boat, BoatFix):
        assert math.hypot(boat.x_m - pose[0], boat.y_m - pose[1]) < 0.005
        assert abs(math.degrees(math.remainder(boat.heading_rad - pose[2], math.tau))) < 1.0


def test_a_calibrated_lens_is_undone_before_the_fit() -> None:
    from tags.types import CameraInfo
    from tools.groundtruth.extract import _Undistorter

    dataset = default_dataset_dir()
    world = load_world(dataset / "world.yaml")
    refs = reference_geometry(world, circle_position_map(world))
    markers = load_markers(dataset / "boat.yaml")
    view = drone_views(np.array([0, 4_000_000_000]), world, SETTINGS,
                       np.random.default_rng(10))[1]
    pose = (1.6, 1.5, -2.4)  # near a corner, where barrel distortion bites
    ideal = render_overhead(view, world, pose, 0.48, 0.26, SETTINGS, np.random.default_rng(11))
    w, h = SETTINGS.width_px, SETTINGS.height_px
    K = np.array([[420.0, 0.0, 0.5 * (w - 1)], [0.0, 420.0, 0.5 * (h - 1)], [0.0, 0.0, 1.0]])
    D = np.array([-0.12, 0.03, 0.0, 0.0, 0.0])
    camera = CameraInfo(w, h, K, D, "plumb_bob")
    # The lens's image: each seen pixel shows the ideal image at its undistorted place.
    grid = np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).reshape(-1, 1, 2)
    source = cv2.undistortPoints(grid.astype(np.float64), K, D, P=K).reshape(h, w, 2)
    seen = cv2.remap(ideal, source[..., 0].astype(np.float32),
                     source[..., 1].astype(np.float32), cv2.INTER_LINEAR)
    errors = {}
    for name, lens in (("lens", _Undistorter(camera, (w, h))), ("none", None)):
        _, boat = measure_frame(seen, refs, markers, GroundtruthSettings(), None, lens)
        errors[name] = (math.hypot(boat.x_m - pose[0], boat.y_m - pose[1])
                        if isinstance(boat, BoatFix) else math.inf)
    assert errors["lens"] < 0.004
    assert errors["none"] > 2.0 * errors["lens"]  # the distortion matters here


def test_out_into_the_runs_own_folder_is_refused_and_its_truth_kept(
        sim_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = (sim_dir / "truth.tum").read_bytes()
    assert berth(["groundtruth", str(sim_dir / "overhead.mp4"), "--out", str(sim_dir)]) == 1
    assert "would be overwritten" in capsys.readouterr().err
    assert (sim_dir / "truth.tum").read_bytes() == before


def test_help_shows_an_example(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        berth(["groundtruth", "--help"])
    assert stop.value.code == 0
    assert "berth groundtruth out/sim7/overhead.mp4" in capsys.readouterr().out


def test_cloud_shadows_lie_on_the_ground_and_move_with_the_wind() -> None:
    from tools.sim.overhead import DroneView, cloud_shadow

    settings = OverheadSettings(**{**SETTINGS.__dict__, "cloud_shadow_depth": 0.5})
    still = DroneView(0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0)
    light = cloud_shadow(still, settings)
    assert light.shape == (SETTINGS.height_px, SETTINGS.width_px)
    assert light.min() < 0.6 and light.max() > 0.99  # shadowed and sunlit ground in view
    # 2 s later with the drone moved by the wind's own displacement, the image is the same:
    # the shadows are carried over the ground by the wind and do not follow the drone.
    dt_s, wind = 2.0, settings.cloud_wind_mps
    dx, dy = wind * dt_s * math.cos(math.pi / 6), wind * dt_s * math.sin(math.pi / 6)
    later = DroneView(int(dt_s * 1e9), 1.0 + dx, dy, 0.0, 1.0, 0.0, 0.0)
    assert np.abs(cloud_shadow(later, settings) - light).max() < 0.02
    # ... while a drone that stays put sees them move.
    assert np.abs(cloud_shadow(DroneView(int(dt_s * 1e9), 1.0, 0.0, 0.0, 1.0, 0.0, 0.0),
                               settings) - light).max() > 0.1


@pytest.mark.parametrize("hard", [{"cloud_shadow_depth": 0.5}, {"jpeg_quality": 40},
                                  {"cloud_shadow_depth": 0.5, "jpeg_quality": 40}])
def test_a_frame_under_cloud_shadow_or_compressed_is_measured_unbiased_or_dropped(
        hard: dict[str, float]) -> None:
    dataset = default_dataset_dir()
    world = load_world(dataset / "world.yaml")
    refs = reference_geometry(world, circle_position_map(world))
    markers = load_markers(dataset / "boat.yaml")
    settings = OverheadSettings(width_px=1920, height_px=1080, metres_per_px=0.0028, **hard)
    rng = np.random.default_rng(21)
    measured = 0
    for i in range(12):
        view = drone_views(np.array([0, int(i * 1.7e9)]), world, settings,
                           np.random.default_rng(i))[1]
        pose = (float(rng.uniform(0.3, 1.8)), float(rng.uniform(-1.5, 1.5)),
                float(rng.uniform(-3.0, 3.0)))
        frame = render_overhead(view, world, pose, 0.48, 0.26, settings,
                                np.random.default_rng(100 + i))
        _, boat = measure_frame(frame, refs, markers, GroundtruthSettings(), None)
        if isinstance(boat, BoatFix):
            measured += 1
            assert math.hypot(boat.x_m - pose[0], boat.y_m - pose[1]) < 0.004
    assert measured >= 8  # most frames survive: the shadows do not blind the extractor


def test_the_references_and_markers_are_found_at_half_the_light() -> None:
    # A cloud's shadow halves the light: hue and saturation stay, only brightness drops,
    # so the colour ranges must not demand bright pixels (they once asked V >= 120 of the
    # yellow circle and lost it here).
    import dataclasses

    dataset = default_dataset_dir()
    world = load_world(dataset / "world.yaml")
    refs = reference_geometry(world, circle_position_map(world))
    markers = load_markers(dataset / "boat.yaml")
    settings = OverheadSettings(width_px=1920, height_px=1080, metres_per_px=0.0028)
    view = drone_views(np.array([0, 2_000_000_000]), world, settings,
                       np.random.default_rng(8))[1]
    pose = (1.2, -0.6, 0.7)
    frame = render_overhead(dataclasses.replace(view, gain=0.5), world, pose, 0.48, 0.26,
                            settings, np.random.default_rng(9))
    fit, boat = measure_frame(frame, refs, markers, GroundtruthSettings(), None)
    assert not isinstance(fit, DropReason), fit
    assert isinstance(boat, BoatFix), boat
    assert math.hypot(boat.x_m - pose[0], boat.y_m - pose[1]) < 0.002
