"""berth report: run-dir reading, scoring and the HTML page, on fake-but-realistic runs."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from slam.association import interpolate_trajectory
from slam.evaluation import evaluate
from slam.trajectory import Trajectory, read_tum
from tags.frames import quat_xyzw_from_rot
from tools.report import build_report, read_run_dir, score_run, write_run_dir
from tools.report.errors import ReportError
from tools.report.rundir import Health, read_health_csv

REPO = Path(__file__).resolve().parents[2]
WORLD = REPO / "datasets" / "pool" / "world.yaml"


def docking_truth(duration_s: float = 40.0, rate_hz: float = 30.0,
                  t0_s: float = 1_700_000_000.0) -> Trajectory:
    """Return a drone-truth-like docking run: a curve from the pool into the berth."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    s = t / duration_s
    # A quarter ellipse from (1.6, 1.8) round to the dock mouth, then straight in to
    # x = -0.2, with a gentle weave on the way.
    angle = np.pi / 2 * np.clip(s / 0.8, 0.0, 1.0)
    weave = 0.08 * np.sin(2 * np.pi * 3 * s) * np.sin(2 * angle)
    x = np.where(s < 0.8, 0.4 + (1.2 + weave) * np.cos(angle), 0.4 - (s - 0.8) / 0.2 * 0.6)
    y = np.where(s < 0.8, 1.8 - (1.8 - weave) * np.sin(angle), 0.0)
    x = np.convolve(np.pad(x, 15, mode="edge"), np.ones(31) / 31, mode="valid")
    y = np.convolve(np.pad(y, 15, mode="edge"), np.ones(31) / 31, mode="valid")
    heading = np.unwrap(np.arctan2(np.gradient(y), np.gradient(x)))
    z = 0.004 * np.sin(2.0 * t)
    quats = np.array([quat_xyzw_from_rot(np.array([[np.cos(h), -np.sin(h), 0.0],
                                                   [np.sin(h), np.cos(h), 0.0],
                                                   [0.0, 0.0, 1.0]])) for h in heading])
    return Trajectory(np.round((t0_s + t) * 1e9).astype(np.int64),
                      np.stack([x, y, z], axis=1), quats)


def fake_estimate(truth: Trajectory, rng: np.random.Generator, noise_m: float,
                  flips: list[tuple[float, float, float]], rate_hz: float = 15.0
                  ) -> tuple[Trajectory, Health]:
    """Return a 15 Hz estimate = truth + noise + flip jumps, and its health rows.

    Args:
        truth: the reference.
        rng: random numbers.
        noise_m: position noise, m.
        flips: (start s, length s, jump m) of each flip jump the estimate suffers.
        rate_hz: camera rate.
    """
    frames_s = np.arange(truth.stamps_s[0] + 0.05, truth.stamps_s[-1] - 0.05, 1.0 / rate_hz)
    stamps = np.round(frames_s * 1e9).astype(np.int64)
    sampled, _ = interpolate_trajectory(truth, stamps)
    positions = sampled.positions_xyz + rng.normal(scale=noise_m, size=(len(stamps), 3))
    rel = frames_s - frames_s[0]
    flip_frames = np.zeros(len(stamps), dtype=np.int64)
    for start, length, jump in flips:
        inside = (rel >= start) & (rel < start + length)
        positions[inside, 1] += jump
        flip_frames[np.flatnonzero(inside)[:1]] = 1
    health = Health(
        t_s=rel.copy(),  # relative seconds: the reader must add the first pose's stamp
        accepted=rng.integers(1, 4, size=len(stamps)),
        rejected=flip_frames + (rng.random(len(stamps)) < 0.05),
        rejected_flip=flip_frames,
        lost=(rel > 20.0) & (rel < 21.0),
        update_ms=rng.gamma(4.0, 1.5, size=len(stamps)),
    )
    # Heading noise about z (the roll and pitch of a boat are observed well).
    yaw_noise = rng.normal(scale=2 * noise_m, size=len(stamps))  # rad, ~1 deg per cm
    dq = np.column_stack([np.zeros((len(stamps), 2)), np.sin(yaw_noise / 2),
                          np.cos(yaw_noise / 2)])
    q = sampled.orientations_quat_xyzw
    # q_est = dq * q (rotations about z commute with the heading: a heading error).
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    dz, dw = dq[:, 2], dq[:, 3]
    quats = np.column_stack([dw * x - dz * y, dw * y + dz * x, dw * z + dz * w,
                             dw * w - dz * z])
    return Trajectory(stamps, positions, quats), health


def make_run_dirs(root: Path) -> list[Path]:
    """Write fg, ekf and pnp run directories on one fake docking bag."""
    rng = np.random.default_rng(42)
    truth = docking_truth()
    specs = {"fg": (0.008, []), "ekf": (0.015, [(12.0, 0.6, 0.12)]),
             "pnp": (0.02, [(8.0, 0.3, 0.35), (12.0, 0.6, -0.3), (27.0, 0.4, 0.25)])}
    out = []
    for name, (noise, flips) in specs.items():
        estimate, health = fake_estimate(truth, rng, noise, flips)
        ev = evaluate(estimate, truth)
        metrics = {
            "estimator": name, "mode": "online", "frames": len(estimate),
            "imu_samples": 8000, "tag_observations": int(health.accepted.sum()),
            "observations_rejected": int(health.rejected.sum()),
            "duration_s": estimate.duration_s, "wall_s": 9.5, "realtime_factor": 4.2,
            "update_ms": {"median": 5.1, "p99": 14.2, "max": 22.0},
            "matched_poses": ev.matched_poses,
            "ape_translation_m": ev.ape.translation.as_dict(),
            "ape_rotation_deg": ev.ape.rotation.as_dict(),
            "max_error_1s_window_m": ev.max_error_1s_window_m,
            "world": str(WORLD), "bag": "pool_docking.bag", "truth": "truth.tum",
            "some_future_key": {"ignored": True},
        }
        out.append(write_run_dir(root / name, estimate, metrics, truth=truth, health=health))
    return out


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Path], Path]:
    root = tmp_path_factory.mktemp("runs")
    dirs = make_run_dirs(root)
    return dirs, build_report(dirs, root / "out" / "report.html")


def test_report_is_one_self_contained_html_page_with_pngs_beside_it(
        report: tuple[list[Path], Path]) -> None:
    _, page = report
    text = page.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    # No external assets: every image is a data URI and nothing is fetched.
    sources = re.findall(r"src='([^']*)'", text)
    assert len(sources) == 4
    assert all(s.startswith("data:image/png;base64,") for s in sources)
    assert "http://" not in text and "https://" not in text and "<link" not in text
    for name in ("plan", "error_time", "states", "histogram"):
        png = page.with_name(f"report_{name}.png")
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert png.stat().st_size > 10_000


def test_report_table_holds_each_runs_rms_and_max_in_cm(report: tuple[list[Path], Path]) -> None:
    dirs, page = report
    text = page.read_text(encoding="utf-8")
    table3 = text[text.index("<table id='table3'>"):]
    table3 = table3[:table3.index("</table>")]
    for run_dir in dirs:
        metrics = json.loads((run_dir / "metrics.json").read_text())
        ape = metrics["ape_translation_m"]
        assert f"{ape['rmse'] * 100:.2f}" in table3
        assert f"{ape['max'] * 100:.2f}" in table3
        assert f"{metrics['max_error_1s_window_m'] * 100:.2f}" in table3
        assert metrics["estimator"] in table3


def test_report_ranks_the_fake_estimators_as_built(report: tuple[list[Path], Path]) -> None:
    dirs, _ = report
    rms = {d.name: score_run(read_run_dir(d)).evaluation.ape.translation.rmse  # type: ignore[union-attr]
           for d in dirs}
    assert rms["fg"] < rms["ekf"] < rms["pnp"]


def test_report_flags_a_metrics_json_that_disagrees_with_the_recomputed_errors(
        tmp_path: Path) -> None:
    run_dir = make_run_dirs(tmp_path)[0]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    metrics["ape_translation_m"]["rmse"] = 0.5
    (run_dir / "metrics.json").write_text(json.dumps(metrics))
    scored = score_run(read_run_dir(run_dir))
    assert any("differs from the recomputed" in note for note in scored.notes)


def test_report_reads_a_run_dir_with_only_an_estimate(tmp_path: Path) -> None:
    truth = docking_truth(duration_s=5.0)
    write_run_dir(tmp_path / "bare", truth, {})
    (tmp_path / "bare" / "metrics.json").unlink()
    run = read_run_dir(tmp_path / "bare")
    assert run.truth is None and run.health is None
    assert run.estimator == "bare"
    page = build_report([tmp_path / "bare"], tmp_path / "r.html")
    assert "no truth.tum" in page.read_text(encoding="utf-8")


def test_health_csv_with_relative_times_is_put_on_the_estimate_clock(tmp_path: Path) -> None:
    path = tmp_path / "health.csv"
    path.write_text("t_s,accepted,rejected,rejected_flip,lost,update_ms\n"
                    "0.0,2,0,0,0,4.1\n0.0667,1,1,1,false,6.0\n")
    health = read_health_csv(path, t0_s=1_700_000_000.0)
    assert health.t_s[1] == pytest.approx(1_700_000_000.0667)
    assert health.rejected_flip.tolist() == [0, 1]
    assert health.lost.tolist() == [False, False]


def test_a_folder_without_estimate_tum_is_a_one_line_error(tmp_path: Path) -> None:
    with pytest.raises(ReportError, match=r"no estimate\.tum"):
        read_run_dir(tmp_path)


def test_written_run_dir_reads_back(tmp_path: Path) -> None:
    truth = docking_truth(duration_s=3.0)
    write_run_dir(tmp_path / "r", truth, {"estimator": "fg"}, truth=truth)
    run = read_run_dir(tmp_path / "r")
    assert np.allclose(run.estimate.positions_xyz, truth.positions_xyz, atol=1e-9)
    assert read_tum(tmp_path / "r" / "truth.tum").stamps_ns.tolist() == truth.stamps_ns.tolist()
    assert run.label == "fg — r"


def test_report_renders_in_headless_chromium_with_tables_and_figures(
        report: tuple[list[Path], Path], tmp_path: Path) -> None:
    from matplotlib.image import imread

    from tools.report.screenshot import find_chromium, screenshot_html

    if find_chromium() is None:
        pytest.skip("chromium is not installed: `make test` installs Debian's when run as "
                    "root (else: sudo apt-get install chromium)")
    _, page = report
    png = screenshot_html(page, tmp_path / "screenshot.png", 1400, 2000)
    pixels = imread(png)[..., :3]
    assert pixels.shape[:2] == (2000, 1400)
    # Not blank: a good share of the page is ink (text, table rules, plots), and the
    # figures bring colour (the plan view's pool and the error colours).
    ink = np.mean(np.min(pixels, axis=2) < 0.85)
    saturation = np.max(pixels, axis=2) - np.min(pixels, axis=2)
    assert ink > 0.05
    assert np.mean(saturation > 0.2) > 0.02


def test_report_rescoring_reuses_the_held_out_intervals_of_metrics_json(tmp_path: Path) -> None:
    truth = docking_truth(duration_s=10.0)
    estimate, health = fake_estimate(truth, np.random.default_rng(3), 0.01, [(1.0, 0.5, 0.3)])
    t0 = int(truth.stamps_ns[0])
    fused = [(t0, t0 + 3_000_000_000)]  # the flip lies inside the fused interval
    metrics = {"estimator": "fg", **evaluate(estimate, truth, fused_intervals_ns=fused).as_dict()}
    write_run_dir(tmp_path / "fg", estimate, metrics, truth=truth, health=health)
    scored = score_run(read_run_dir(tmp_path / "fg"))
    assert scored.evaluation is not None
    assert scored.evaluation.matched_poses == metrics["matched_poses"] < len(estimate)
    assert not any("differs" in note for note in scored.notes)
    assert scored.evaluation.ape.translation.max < 0.1


def test_report_finds_the_world_beside_the_runs_when_metrics_json_names_none(
        tmp_path: Path) -> None:
    truth = docking_truth(duration_s=3.0)
    write_run_dir(tmp_path / "fg", truth, {"estimator": "fg"}, truth=truth)
    (tmp_path / "world.yaml").write_text(WORLD.read_text())
    assert read_run_dir(tmp_path / "fg").world_path == tmp_path / "world.yaml"


def test_plan_view_is_framed_by_pool_and_truth_not_by_a_diverged_estimate() -> None:
    from planning.world import load_world
    from tools.report.figures import plan_limits

    world = load_world(WORLD)
    truth = docking_truth(duration_s=5.0)
    limits = plan_limits(world, [truth])
    assert limits is not None
    x_min, x_max, y_min, y_max = limits
    assert x_min <= world.pool.x_min_m and x_max >= world.pool.x_max_m
    assert y_min <= world.pool.y_min_m and y_max >= world.pool.y_max_m
    assert x_max - x_min < world.pool.x_max_m - world.pool.x_min_m + 1.0


def test_health_csv_with_bag_clock_times_is_kept_as_is(tmp_path: Path) -> None:
    path = tmp_path / "health.csv"
    path.write_text("t_s,accepted,rejected,rejected_flip,lost,update_ms,extra\n"
                    "1700000000.5,2,0,0,1,4.1,x\n")
    health = read_health_csv(path, t0_s=1_700_000_000.0)
    assert health.t_s.tolist() == [1_700_000_000.5]
    assert health.lost.tolist() == [True]


def test_one_estimate_scored_against_two_truths_is_told_apart_by_folder_and_truth(
        tmp_path: Path) -> None:
    # issue 15's page: a run scored against the simulator's truth beside the same run
    # scored against the video-derived truth. Same estimator and label in both folders.
    from tools.report.build import score_runs

    truth = docking_truth(duration_s=6.0)
    video = Trajectory(truth.stamps_ns, truth.positions_xyz + 0.002,
                       truth.orientations_quat_xyzw)
    estimate, health = fake_estimate(truth, np.random.default_rng(5), 0.01, [])
    dirs = []
    for name, reference, source in (("fg_sim", truth, "/runs/sim7/truth.tum"),
                                    ("fg_video", video, "/runs/gt7/truth.tum")):
        metrics = {"estimator": "fg", "mode": "online", "label": "fg (online)",
                   "truth": source}
        dirs.append(write_run_dir(tmp_path / name, estimate, metrics, truth=reference,
                                  health=health))
    labels = [run.label for run in score_runs(dirs)]
    assert labels == ["fg (online) — fg_sim", "fg (online) — fg_video"]
    html = build_report(dirs, tmp_path / "report.html").read_text()
    assert "sim7/truth.tum" in html and "gt7/truth.tum" in html
