"""`berth evaluate --association nearest` against evo_ape on the same TUM files (evo: GPL,
test-only)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from slam.association import interpolate_trajectory
from slam.trajectory import Trajectory, write_tum
from tests.slam.metrics_fixtures import boat_truth, noisy_copy
from tools.cli.main import main

evo_file_interface = pytest.importorskip("evo.tools.file_interface")
evo_sync = pytest.importorskip("evo.core.sync")
evo_metrics = pytest.importorskip("evo.core.metrics")
evo_main_ape = pytest.importorskip("evo.main_ape")

_STATS = ("rmse", "mean", "median", "std", "min", "max", "sse")


def _jittered_estimate(truth: Trajectory, rate_hz: float, seed: int) -> Trajectory:
    """Return a noisy estimate at `rate_hz` whose stamps wander 0-25 ms off the truth's."""
    rng = np.random.default_rng(seed)
    step_ns = round(1e9 / rate_hz)
    stamps = np.arange(truth.stamps_ns[0] + step_ns, truth.stamps_ns[-1] - step_ns, step_ns)
    # Uniform jitter of +-12.5 ms: against a 30 Hz truth (33 ms apart) a good share of the
    # stamps lie 5-16 ms from the nearest truth pose, either side of evo's 10 ms.
    stamps = stamps + rng.integers(-12_500_000, 12_500_000, len(stamps))
    at, valid = interpolate_trajectory(truth, np.sort(stamps))
    assert valid.all()
    return noisy_copy(at, rng, sigma_m=0.02, sigma_rad=0.02)


def _evo_ape(ref: Path, est: Path, max_diff_s: float, offset_s: float,
             relation: object) -> tuple[int, dict[str, float]]:
    """Return (pairs, statistics) exactly as `evo_ape tum REF EST --t_max_diff --t_offset`."""
    traj_ref = evo_file_interface.read_tum_trajectory_file(str(ref))
    traj_est = evo_file_interface.read_tum_trajectory_file(str(est))
    traj_ref, traj_est = evo_sync.associate_trajectories(
        traj_ref, traj_est, max_diff=max_diff_s, offset_2=offset_s)
    result = evo_main_ape.ape(traj_ref, traj_est, relation)
    return traj_est.num_poses, {k: float(v) for k, v in result.stats.items()}


@pytest.mark.parametrize(("rate_hz", "max_diff_s", "offset_s"), [
    (15.0, 0.01, 0.0),     # estimate sparser than the truth: evo walks the estimate
    (15.0, 0.005, 0.003),  # a tighter window and a clock offset
    (45.0, 0.01, 0.0),     # estimate denser than the truth: evo walks the truth
])
def test_nearest_association_statistics_equal_evo_ape_to_1e6(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], rate_hz: float,
        max_diff_s: float, offset_s: float) -> None:
    truth = boat_truth(duration_s=20.0, rate_hz=30.0, t0_s=1_700_000_000.0)
    estimate = _jittered_estimate(truth, rate_hz, seed=int(rate_hz * 1000 * max_diff_s))
    write_tum(tmp_path / "ref.tum", truth)
    write_tum(tmp_path / "est.tum", estimate)
    argv = ["evaluate", str(tmp_path / "est.tum"), "--truth", str(tmp_path / "ref.tum"),
            "--association", "nearest", "--t-max-diff", str(max_diff_s),
            "--t-offset", str(offset_s), "--json"]
    assert main(argv) == 0
    ours = json.loads(capsys.readouterr().out)
    pairs, theirs = _evo_ape(tmp_path / "ref.tum", tmp_path / "est.tum", max_diff_s, offset_s,
                             evo_metrics.PoseRelation.translation_part)
    # Some but not all poses pair up: the window decides, so the matching is exercised.
    assert 0.3 * len(estimate) < pairs < len(estimate) or rate_hz > 30.0
    assert ours["matched_poses"] == pairs
    for key in _STATS:
        assert ours["ape_translation_m"][key] == pytest.approx(theirs[key], abs=1e-6), key
    _, theirs_rot = _evo_ape(tmp_path / "ref.tum", tmp_path / "est.tum", max_diff_s, offset_s,
                             evo_metrics.PoseRelation.rotation_angle_deg)
    for key in _STATS:
        assert ours["ape_rotation_deg"][key] == pytest.approx(theirs_rot[key], abs=1e-6), key


def test_interpolated_association_is_the_default_and_keeps_every_pose(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = boat_truth(duration_s=10.0, rate_hz=30.0, t0_s=1_700_000_000.0)
    estimate = _jittered_estimate(truth, 15.0, seed=5)
    write_tum(tmp_path / "ref.tum", truth)
    write_tum(tmp_path / "est.tum", estimate)
    assert main(["evaluate", str(tmp_path / "est.tum"), "--truth", str(tmp_path / "ref.tum"),
                 "--json"]) == 0
    ours = json.loads(capsys.readouterr().out)
    assert ours["association"] == "interpolate"
    assert ours["matched_poses"] == len(estimate)
    with pytest.raises(SystemExit):
        main(["evaluate", "--help"])
    assert "interpolate (default)" in " ".join(capsys.readouterr().out.split())
