"""The closed loop: fast camera, estimator in the loop, Monte Carlo determinism, CLI."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from control.boat import load_boat
from planning.world import default_dataset_dir, load_world
from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tags.frames import pose2d_to_pose3
from tools.docking.camera import FastCamera, FastCameraNoise, tag_view
from tools.docking.loop import LoopConfig, run_loop
from tools.docking.montecarlo import McConfig, run_monte_carlo, sample_runs, summarize

DATASET = default_dataset_dir()
WORLD = load_world(DATASET / "world.yaml")
BOAT = load_boat(DATASET / "boat.yaml")
CAMERA = CameraModel(load_camera_info(DATASET / "camera.yaml"))


def _camera(**changes: object) -> FastCamera:
    noise = replace(FastCameraNoise(dropout_probability=0.0, false_rate_per_frame=0.0,
                                    mirrored_flips=False), **changes)
    return FastCamera(WORLD, CAMERA, noise, np.random.default_rng(0))


def test_fast_camera_sees_the_dock_tags_with_corner_noise() -> None:
    T_map_cam = pose2d_to_pose3(1.0, 0.0, math.pi).compose(BOAT.rig.T_base_cam)
    observations = _camera().observe(0, T_map_cam, 0.0, 0.0)
    ids = {o.tag_id for o in observations}
    assert {0, 1, 2} <= ids
    exact = _camera(corner_sigma_px=0.0).observe(0, T_map_cam, 0.0, 0.0)
    noisy = {o.tag_id: o.corners_px for o in observations}
    offsets = np.concatenate([noisy[o.tag_id] - o.corners_px for o in exact]).ravel()
    assert 0.2 < float(np.std(offsets)) < 0.8


def test_fast_camera_loses_tags_to_motion_blur() -> None:
    T_map_cam = pose2d_to_pose3(1.0, 0.0, math.pi).compose(BOAT.rig.T_base_cam)
    camera = _camera()
    assert camera.observe(0, T_map_cam, 3.0, 0.0) == []
    assert camera.counts["blurred"] >= 3


def test_mirrored_flip_region_swaps_the_branches() -> None:
    T_map_cam = pose2d_to_pose3(1.2, 0.0, math.pi).compose(BOAT.rig.T_base_cam)
    cam_xy = np.asarray(T_map_cam.translation())[:2]
    from tools.sim.flip_regions import FlipRegion

    r = float(np.hypot(*cam_xy))
    region = FlipRegion(0, r - 0.1, r + 0.1, -1.0, 1.0, 2.0)
    plain = _camera(corner_sigma_px=0.0).observe(0, T_map_cam, 0.0, 0.0)
    flipping = FastCamera(WORLD, CAMERA, FastCameraNoise(
        corner_sigma_px=0.0, dropout_probability=0.0, false_rate_per_frame=0.0),
        np.random.default_rng(0), regions=(region,))
    flipped = flipping.observe(0, T_map_cam, 0.0, 0.0)
    by_id = {o.tag_id: o for o in plain}
    tag0 = next(o for o in flipped if o.tag_id == 0)
    assert tag0.solutions[0].reprojection_rms_px >= by_id[0].solutions[0].reprojection_rms_px
    assert tag0.solutions[0].reprojection_rms_px == by_id[0].solutions[1].reprojection_rms_px
    assert np.allclose(tag0.solutions[0].T_cam_tag.matrix(),
                       by_id[0].solutions[1].T_cam_tag.matrix())


def test_estimator_in_the_loop_tracks_the_true_pose() -> None:
    result = run_loop(LoopConfig((1.2, -0.6, 2.5), estimator="ekf", duration_s=6.0, seed=5),
                      WORLD, BOAT, camera=CAMERA)
    rows = result.rows
    moved = math.hypot(rows["x_m"][-1] - rows["x_m"][0], rows["y_m"][-1] - rows["y_m"][0])
    assert moved > 0.2
    error = np.hypot(rows["est_x_m"] - rows["x_m"], rows["est_y_m"] - rows["y_m"])
    assert float(np.median(error[len(error) // 4:])) < 0.03


def test_parallel_monte_carlo_equals_serial() -> None:
    config = McConfig(starts=2, seed=3, estimator="truth", duration_s=3.0)
    serial = run_monte_carlo(config, WORLD, BOAT)
    parallel = run_monte_carlo(replace(config, jobs=2), WORLD, BOAT)
    for run in serial + parallel:
        assert run.pop("cpu_s") > 0  # a measurement of the run, not its result
    assert json.dumps(serial, sort_keys=True) == json.dumps(parallel, sort_keys=True)
    summary = summarize(config, serial)
    for key in ("starts", "docked", "success_rate", "final_position_error_m",
                "final_heading_error_deg", "arrival_speed_mps", "cross_track_rmse_m",
                "time_to_dock_s", "wall_contacts", "seeds", "failures"):
        assert key in summary
    assert summary["starts"] == 2


@pytest.mark.parametrize("start", [(1.21, -0.18, -1.75), (0.89, -1.14, 2.39)])
def test_dock_controller_docks_and_holds_from_development_starts(
        start: tuple[float, float, float]) -> None:
    # True state, no drift, four thrust-noise seeds: the start facing across the pool
    # needs a spin on the spot, a sharp corner at the approach point and a slow arrival.
    # The hold is the fragile part (a resting hull has no lateral authority: residual
    # sway drifts it onto a finger), so one seed in four may fail. The ILOS controller this
    # replaced (until 40ba4f7) docked none of the eight.
    docked = []
    for seed in range(1, 5):
        config = LoopConfig(start, estimator="truth", seed=seed, current_mps=(0.0, 0.0))
        metrics = run_loop(config, WORLD, BOAT).metrics
        docked.append(metrics["success"])
        if metrics["success"]:
            assert metrics["final_position_error_m"] < 0.05
            assert metrics["arrival_speed_mps"] < 0.05
    assert sum(docked) >= 3, docked


def test_starts_are_free_and_cover_the_pool() -> None:
    runs = sample_runs(McConfig(starts=60, seed=4), WORLD, BOAT)
    xy = np.array([r.start[:2] for r in runs])
    assert xy[:, 1].min() < -1.5 and xy[:, 1].max() > 1.5
    assert all(math.hypot(*r.current_mps) <= 0.1 + 1e-12 for r in runs)
    assert len({r.seed for r in runs}) == 60


def test_dock_mc_cli_writes_json_and_html(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                          ) -> None:
    from tools.cli.dock_mc import main

    assert main(["--starts", "1", "--seed", "2", "--estimator", "truth", "--duration", "2",
                 "--out", str(tmp_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["starts"] == 1
    assert "data:image/png;base64," in (tmp_path / "index.html").read_text()


def test_imu_specific_force_is_the_rigid_body_acceleration_plus_gravity() -> None:
    from control.dynamics import derivatives
    from tools.docking.loop import _specific_force_imu

    rng = np.random.default_rng(2)
    lever = np.array([0.12, -0.05, 0.08])
    for _ in range(5):
        state = np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-0.3, 0.3, 3)])
        d = derivatives(state, rng.uniform(-1, 1, 3), BOAT)
        u, v, r, du, dv, dr = *state[3:], *d[3:]
        rel = lever - np.array([BOAT.cg_offset_m[0], BOAT.cg_offset_m[1], 0.0])
        omega, alpha = np.array([0.0, 0.0, r]), np.array([0.0, 0.0, dr])
        expected = (np.array([du - r * v, dv + r * u, 0.0]) + np.cross(alpha, rel)
                    + np.cross(omega, np.cross(omega, rel)) + np.array([0.0, 0.0, 9.80665]))
        got = _specific_force_imu(state, d, BOAT, np.eye(3), lever)
        assert np.allclose(got, expected, atol=1e-4)


def test_a_replan_that_fails_keeps_the_old_path(monkeypatch: pytest.MonkeyPatch) -> None:
    # ekf and pnp in the loop can report the boat outside the pool; planning from there
    # raises, and the run must go on (counted) instead of ending as an error.
    import tools.docking.loop as loop
    from planning.errors import PlanningError
    from planning.planners import make_planner

    class FailsAfterFirst:
        def __init__(self) -> None:
            self.inner, self.calls = make_planner("wavefront", WORLD), 0

        def plan(self, x: float, y: float, heading: float) -> object:
            self.calls += 1
            if self.calls > 1:
                raise PlanningError(f"start ({x:.2f}, {y:.2f}) is outside the pool")
            return self.inner.plan(x, y, heading)

    monkeypatch.setattr(loop, "make_planner", lambda name, world: FailsAfterFirst())
    # A 0.25 m/s drift (well above the boat's cruise speed: no crab can stem it) pushes it
    # more than 0.35 m off its first path. (At 0.15 m/s the controller, crabbing into the
    # drift, holds the path either way.)
    config = LoopConfig((1.5, 1.5, -1.6), estimator="truth", seed=1, duration_s=25.0,
                        current_mps=(0.0, -0.25))
    metrics = run_loop(config, WORLD, BOAT).metrics
    assert metrics["replan_failures"] >= 1
    assert metrics["replans"] == 0


def test_rendered_camera_in_the_loop_detects_the_tags_the_boat_sees() -> None:
    # 1.2 s of the render path (18 rendered, compressed and detected frames, ~6 s CPU):
    # every frame from this start sees the dock tags, and fg, fed only what berth's
    # detector found, stays within a centimetre of the truth.
    result = run_loop(LoopConfig((1.2, 0.1, 3.0), estimator="fg", duration_s=1.2, seed=5,
                                 camera_kind="render", record_every=4), WORLD, BOAT,
                      camera=CAMERA)
    counts = result.camera_counts
    assert counts["frames"] >= 17
    assert counts["detections"] >= 3 * counts["frames"]
    rows = result.rows
    error = np.hypot(rows["est_x_m"] - rows["x_m"], rows["est_y_m"] - rows["y_m"])
    assert float(np.max(error[len(error) // 3:])) < 0.01
    with pytest.raises(ValueError, match="camera_kind"):
        run_loop(LoopConfig((1.2, 0.1, 3.0), estimator="fg", duration_s=0.1,
                            camera_kind="drawn"), WORLD, BOAT, camera=CAMERA)


@pytest.mark.slow
def test_the_fast_camera_expects_as_many_tags_as_the_detector_finds_in_rendered_frames(
) -> None:
    # The fast camera stands in for render + detect in every Monte Carlo run, so its
    # detection model must agree with berth's detector on rendered frames. Its parameters
    # were fitted on development seed 11; this checks seed 13's docking poses. The
    # expectation (sum of detection probabilities) needs no random draws.
    from tools.docking.render_camera import RenderCamera
    from tools.sim.alvar import visible_tags

    noise = FastCameraNoise()
    render = RenderCamera.for_world(WORLD, CAMERA, BOAT.rig.T_base_cam, 13)
    runs = sample_runs(McConfig(starts=2, seed=13, estimator="truth"), WORLD, BOAT)
    expected = found = 0.0
    for spec in runs:
        rows = run_loop(LoopConfig(spec.start, estimator="truth", seed=spec.seed,
                                   duration_s=40.0), WORLD, BOAT).rows
        for i in range(0, len(rows["t_s"]), 40):
            T_map_cam = pose2d_to_pose3(float(rows["x_m"][i]), float(rows["y_m"][i]),
                                        float(rows["psi_rad"][i])).compose(BOAT.rig.T_base_cam)
            found += len(render.observe(int(rows["t_s"][i] * 1e9), T_map_cam,
                                        float(rows["r_radps"][i]), 0.0))
            for spec_t, T_cam_tag in visible_tags(T_map_cam, WORLD, CAMERA, noise.visibility):
                _, side_px, angle_deg = tag_view(CAMERA, T_cam_tag, spec_t.size_m)
                expected += noise.detection_probability(side_px, angle_deg)
    assert found > 100
    assert abs(expected - found) / found < 0.1, (expected, found)


def test_fg_in_the_loop_saturates_the_motors_little_more_than_truth() -> None:
    # fg's velocity carries ~2 cm/s of noise; read raw, the course law turned it into
    # torque and the pair saturated on a quarter of the steps (truth: 4 %), and this start
    # docked only at 60 s. The controller's model-filtered velocity (control/drift.py)
    # brings that to about one in eight. Development seed 5's first start, no drift.
    spec = sample_runs(McConfig(starts=1, seed=5, max_drift_mps=0.0), WORLD, BOAT)[0]
    config = LoopConfig(spec.start, estimator="fg", seed=spec.seed, duration_s=60.0)
    metrics = run_loop(config, WORLD, BOAT).metrics
    assert metrics["estimate_error_median_m"] < 0.01
    assert metrics["success"], metrics["failure_cause"]
    assert metrics["saturated_fraction"] < 0.18
