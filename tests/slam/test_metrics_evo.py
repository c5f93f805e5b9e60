"""berth's metrics against evo's own code on the same arrays (evo: GPL, test-only)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from slam.alignment import Alignment
from slam.association import interpolate_trajectory
from slam.evaluation import evaluate
from slam.metrics import DeltaUnit, ErrorStats, relative_pose_errors
from slam.trajectory import Trajectory
from tests.slam.metrics_fixtures import boat_truth, noisy_copy

evo_metrics = pytest.importorskip("evo.core.metrics")
evo_trajectory = pytest.importorskip("evo.core.trajectory")
evo_main_ape = pytest.importorskip("evo.main_ape")
evo_main_rpe = pytest.importorskip("evo.main_rpe")

TOLERANCE = 1e-9


def _to_evo(trajectory: Trajectory) -> object:
    quat_wxyz = trajectory.orientations_quat_xyzw[:, [3, 0, 1, 2]]
    return evo_trajectory.PoseTrajectory3D(trajectory.positions_xyz.copy(), quat_wxyz.copy(),
                                           trajectory.stamps_s.copy())


def _pair() -> tuple[Trajectory, Trajectory]:
    truth = boat_truth(duration_s=20.0)
    estimate = noisy_copy(truth, np.random.default_rng(11), sigma_m=0.02, sigma_rad=0.02)
    # A rigid offset and a little scale so that alignment has something to do.
    estimate = Trajectory(estimate.stamps_ns, estimate.positions_xyz * 1.01 + [0.05, -0.03, 0.01],
                          estimate.orientations_quat_xyzw)
    return estimate, truth


def _evo_stats(result: object) -> dict[str, float]:
    return {k: float(v) for k, v in result.stats.items()}  # type: ignore[attr-defined]


def _max_difference(ours: ErrorStats, theirs: dict[str, float]) -> float:
    return max(abs(v - theirs[k]) for k, v in ours.as_dict().items())


@pytest.mark.parametrize(("alignment", "evo_align", "evo_scale"), [
    (Alignment.NONE, False, False), (Alignment.SE3, True, False), (Alignment.SIM3, True, True)])
def test_ape_statistics_equal_evo_to_1e9(alignment: Alignment, evo_align: bool,
                                         evo_scale: bool) -> None:
    estimate, truth = _pair()
    ours = evaluate(estimate, truth, alignment=alignment)
    assert ours.matched_poses == len(truth)
    for relation, our_stats in ((evo_metrics.PoseRelation.translation_part, ours.ape.translation),
                                (evo_metrics.PoseRelation.rotation_angle_deg, ours.ape.rotation)):
        theirs = evo_main_ape.ape(_to_evo(truth), _to_evo(estimate), relation,
                                  align=evo_align, correct_scale=evo_scale)
        assert _max_difference(our_stats, _evo_stats(theirs)) < TOLERANCE
        np.testing.assert_allclose(
            our_stats.as_dict()["rmse"], _evo_stats(theirs)["rmse"], rtol=0, atol=TOLERANCE)
        if alignment is not Alignment.NONE:
            np.testing.assert_allclose(ours.transform.matrix,
                                       theirs.np_arrays["alignment_transformation_sim3"],
                                       atol=1e-12)


@pytest.mark.parametrize(("delta", "unit", "all_pairs"), [
    (1, DeltaUnit.FRAMES, False), (7, DeltaUnit.FRAMES, False), (7, DeltaUnit.FRAMES, True),
    (0.5, DeltaUnit.METRES, False), (0.5, DeltaUnit.METRES, True)])
def test_rpe_statistics_equal_evo_to_1e9(delta: float, unit: DeltaUnit, all_pairs: bool) -> None:
    estimate, truth = _pair()
    evo_unit = evo_metrics.Unit.frames if unit is DeltaUnit.FRAMES else evo_metrics.Unit.meters
    rpe = relative_pose_errors(estimate, truth, delta, unit, all_pairs=all_pairs)
    for relation, our_stats in ((evo_metrics.PoseRelation.translation_part, rpe.translation),
                                (evo_metrics.PoseRelation.rotation_angle_deg, rpe.rotation)):
        theirs = evo_main_rpe.rpe(_to_evo(truth), _to_evo(estimate), relation, delta=delta,
                                  delta_unit=evo_unit, all_pairs=all_pairs)
        assert len(theirs.np_arrays["error_array"]) == len(rpe)
        assert _max_difference(our_stats, _evo_stats(theirs)) < TOLERANCE


def test_interpolated_reference_equals_evo_interpolation() -> None:
    truth = boat_truth(duration_s=5.0)
    query = truth.stamps_ns[3:-3] + 11_000_000
    ours, valid = interpolate_trajectory(truth, query)
    assert valid.all()
    theirs = _to_evo(truth).interpolate(ours.stamps_s)  # type: ignore[attr-defined]
    np.testing.assert_allclose(ours.positions_xyz, theirs.positions_xyz, atol=1e-12)
    dots = np.abs(np.sum(ours.orientations_quat_xyzw
                         * theirs.orientations_quat_wxyz[:, [1, 2, 3, 0]], axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)


def test_evo_nearest_matching_drops_poses_that_berth_interpolation_keeps() -> None:
    truth = boat_truth(duration_s=10.0, rate_hz=30.0)
    stamps = truth.stamps_ns[1:-2:2] + 16_000_000  # 15 Hz, 16 ms out of phase
    estimate, _ = interpolate_trajectory(truth, stamps)
    evo_sync = pytest.importorskip("evo.core.sync")
    with pytest.raises(evo_sync.SyncException):
        evo_sync.associate_trajectories(copy.deepcopy(_to_evo(truth)), _to_evo(estimate))
    assert evaluate(estimate, truth).matched_poses == len(estimate)
