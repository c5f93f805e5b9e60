"""The iterative-PnP flip source: OpenCV's solver on noisy corners, recorded in flips.csv."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from planning.world import default_dataset_dir, load_world
from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info
from tags.frames import pose2d_to_pose3
from tags.rig import load_rig
from tools.sim.alvar import AlvarMode, AlvarNoise, FlipSource
from tools.sim.alvar_pnp import WRONG_ROTATION_DEG, PnpCornerNoise, simulate_alvar_pnp

DATASET = default_dataset_dir()


@pytest.fixture(scope="module")
def setup() -> tuple:
    world = load_world(DATASET / "world.yaml")
    camera = CameraModel(load_camera_info(DATASET / "camera.yaml"))
    rig = load_rig(DATASET / "boat.yaml")
    return world, camera, rig


def test_corner_noise_is_tenths_of_a_pixel_near_and_pixels_small_oblique_and_blurred() -> None:
    noise = PnpCornerNoise()
    near_x, near_y = noise.std_px(150.0, 0.0, 0.0)
    assert 0.1 <= near_x == near_y < 0.3
    far_x, far_y = noise.std_px(15.0, math.radians(60.0), 0.0)
    assert 1.0 < far_y == far_x < 3.0
    # Yaw blur smears along x only.
    blur_x, blur_y = noise.std_px(15.0, math.radians(60.0), 6.0)
    assert blur_y == far_y and blur_x > far_x + 0.5


def _approach(rig: object, x_m: float, count: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    return [pose2d_to_pose3(x_m, float(y), math.pi).compose(rig.T_base_cam)  # type: ignore[attr-defined]
            for y in rng.uniform(-0.5, 0.5, count)]


def test_without_noise_the_iterative_pnp_reports_the_truth(setup: tuple) -> None:
    world, camera, rig = setup
    poses = _approach(rig, 1.2, 10, 0)
    silent = PnpCornerNoise(floor_std_px=0.0, size_std_px=0.0, blur_fraction=0.0)
    for mode in AlvarMode:
        reports, events = simulate_alvar_pnp(list(range(10)), poses, [0.0] * 10, world,
                                             camera, AlvarNoise(), np.random.default_rng(1),
                                             mode=mode, corner_noise=silent)
        assert not events
        assert sum(len(r.detections) for r in reports) >= 20
        for report, T_map_cam in zip(reports, poses):
            for d in report.detections:
                spec = next(s for s in world.tags if s.tag_id == d.tag_id)
                assert d.T_cam_tag.equals(T_map_cam.inverse().compose(spec.T_map_tag), 1e-5)


def test_noise_makes_single_tag_flips_that_bundles_mostly_avoid(setup: tuple) -> None:
    world, camera, rig = setup
    poses = _approach(rig, 1.6, 40, 2)
    stamps = list(range(40))
    single, single_events = simulate_alvar_pnp(stamps, poses, [0.3] * 40, world, camera,
                                               AlvarNoise(), np.random.default_rng(3))
    flips = [e for e in single_events if e.kind == "mirror"]
    # Flips the solver made: some reports sit on the other branch, tens of degrees off.
    assert len(flips) >= 5
    assert all(e.branch_angle_deg > WRONG_ROTATION_DEG for e in flips)
    # Each row's error is the reported pose's own.
    by_key = {(r.stamp_ns, d.tag_id): d for r in single for d in r.detections}
    for e in flips[:5]:
        d = by_key[(e.stamp_ns, e.tag_id)]
        T_map_cam = poses[e.stamp_ns]
        spec = next(s for s in world.tags if s.tag_id == e.tag_id)
        implied = spec.T_map_tag.compose(d.T_cam_tag.inverse())
        assert e.camera_error_m == pytest.approx(
            float(np.linalg.norm(implied.translation() - T_map_cam.translation())), abs=1e-9)
    _, bundle_events = simulate_alvar_pnp(stamps, poses, [0.3] * 40, world, camera,
                                          AlvarNoise(), np.random.default_rng(3),
                                          mode=AlvarMode.BUNDLE)
    assert len(bundle_events) < 0.2 * len(single_events)


def test_a_pnp_flip_run_writes_its_source_and_rows_and_reads_back(tmp_path: Path) -> None:
    from tools.cli.sim import build_parser
    from tools.sim.config import SimConfig
    from tools.sim.run import run_simulation

    args = build_parser().parse_args(["--alvar", "--alvar-flips", "pnp", "--out", "x"])
    assert args.alvar_flips == "pnp"
    config = SimConfig(seed=11, duration_s=8.0, alvar=True, alvar_flips=FlipSource.PNP,
                       images=False, progress=False)
    summary = run_simulation(config, tmp_path)
    text = (tmp_path / "flips.csv").read_text()
    assert text.startswith("# flip source: pnp")
    assert "kind,corner_std_px" in text
    rows = [line.split(",") for line in text.splitlines() if line[:1].isdigit()]
    assert summary.flips == len(rows) > 0
    assert {row[6] for row in rows} <= {"mirror", "rotation", "noise"}
    recorded = json.loads((tmp_path / "sim.json").read_text())["config"]
    assert recorded["alvar_flips"] == "pnp"
    assert SimConfig.from_dict(recorded).alvar_flips is FlipSource.PNP


def test_runs_that_share_the_planar_simulation_match_fresh_runs(tmp_path: Path) -> None:
    from tools.sim import run as sim_run
    from tools.sim.config import SimConfig

    base = SimConfig(seed=12, duration_s=6.0, alvar=True, alvar_mode=AlvarMode.BUNDLE,
                     images=False, progress=False)
    pnp = SimConfig(seed=12, duration_s=6.0, alvar=True, alvar_mode=AlvarMode.BUNDLE,
                    alvar_flips=FlipSource.PNP, images=False, progress=False)
    sim_run._PLANAR_CACHE.clear()
    sim_run.run_simulation(base, tmp_path / "mirror")
    sim_run.run_simulation(pnp, tmp_path / "shared")  # reuses the mirror run's planar sim
    assert len(sim_run._PLANAR_CACHE) == 1
    sim_run._PLANAR_CACHE.clear()
    sim_run.run_simulation(pnp, tmp_path / "fresh")
    for name in ("truth.tum", "flips.csv", "run.bag"):
        assert (tmp_path / "shared" / name).read_bytes() == (tmp_path / "fresh" / name
                                                              ).read_bytes(), name
