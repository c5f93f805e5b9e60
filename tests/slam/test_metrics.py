"""Behaviour of slam.metrics, slam.association and slam.alignment on synthetic truth."""

from __future__ import annotations

import numpy as np
import pytest

from slam.alignment import Alignment, SimilarityTransform, align, yaw_alignment
from slam.association import associate, interpolate_trajectory, slerp_xyzw
from slam.errors import TrajectoryError
from slam.evaluation import evaluate
from slam.metrics import (
    DeltaUnit,
    ErrorStats,
    absolute_pose_errors,
    held_out_mask,
    max_window_rms,
    relative_pose_errors,
    rotation_angle_rad,
    rotation_matrices,
    segment_errors,
    segment_lengths_from_fractions,
)
from slam.trajectory import Trajectory
from tags.frames import quat_xyzw_from_rot
from tests.slam.metrics_fixtures import boat_truth, noisy_copy, random_rotation, rot_z


def _linear_motion(stamps_s: np.ndarray) -> Trajectory:
    # Constant velocity and constant angular rate about a fixed axis: lerp + slerp is exact.
    axis = np.array([0.3, -0.2, 0.9]) / np.linalg.norm([0.3, -0.2, 0.9])
    positions = np.outer(stamps_s, [0.4, -0.1, 0.05]) + np.array([1.0, 2.0, 0.0])
    angles = 0.5 * stamps_s  # rad
    quats = np.column_stack([np.outer(np.sin(angles / 2), axis), np.cos(angles / 2)])
    return Trajectory(np.round(stamps_s * 1e9).astype(np.int64), positions, quats)


def test_interpolation_is_exact_on_linear_motion() -> None:
    reference = _linear_motion(np.arange(0.0, 3.0, 1 / 30))
    query_s = np.arange(0.013, 2.9, 1 / 15)
    truth_at_query = _linear_motion(query_s)
    interpolated, valid = interpolate_trajectory(reference, truth_at_query.stamps_ns)
    assert valid.all()
    np.testing.assert_allclose(interpolated.positions_xyz, truth_at_query.positions_xyz,
                               atol=1e-12)
    dots = np.abs(np.sum(interpolated.orientations_quat_xyzw
                         * truth_at_query.orientations_quat_xyzw, axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)


def test_interpolation_at_an_existing_stamp_returns_that_pose_bit_for_bit() -> None:
    reference = boat_truth(duration_s=2.0)
    out, valid = interpolate_trajectory(reference, reference.stamps_ns[5:9])
    assert valid.all()
    assert np.array_equal(out.positions_xyz, reference.positions_xyz[5:9])
    assert np.array_equal(out.orientations_quat_xyzw, reference.orientations_quat_xyzw[5:9])


def test_interpolation_refuses_gaps_longer_than_the_maximum_and_never_extrapolates() -> None:
    stamps_s = np.concatenate([np.arange(0.0, 1.0, 0.1), np.arange(1.5, 2.0, 0.1)])
    reference = _linear_motion(stamps_s)
    query = np.round(np.array([-0.05, 0.55, 1.2, 1.55, 2.5]) * 1e9).astype(np.int64)
    _, valid = interpolate_trajectory(reference, query, max_gap_s=0.2)
    assert valid.tolist() == [False, True, False, True, False]


def test_association_keeps_every_estimate_pose_of_a_15hz_run_against_30hz_truth() -> None:
    truth = boat_truth(rate_hz=30.0)
    # A 15 Hz estimate whose clock is 16 ms out of phase with the truth: evo's 10 ms
    # nearest-neighbour rule would drop every pose.
    stamps = truth.stamps_ns[1:-2:2] + 16_000_000
    estimate, valid = interpolate_trajectory(truth, stamps)
    association = associate(estimate, truth)
    assert association.matched == len(estimate) == int(valid.sum())
    assert association.unmatched == 0
    assert association.estimate.stamps_ns.tolist() == association.reference.stamps_ns.tolist()


def test_slerp_takes_the_short_arc_when_quaternion_signs_differ() -> None:
    q0 = np.array([[0.0, 0.0, 0.0, 1.0]])
    half = np.array([[0.0, 0.0, np.sin(0.1), np.cos(0.1)]])
    mid = slerp_xyzw(q0, -half, np.array([0.5]))
    np.testing.assert_allclose(np.abs(mid[0]), [0.0, 0.0, np.sin(0.05), np.cos(0.05)],
                               atol=1e-15)


@pytest.mark.parametrize("with_scale", [False, True])
def test_umeyama_alignment_recovers_a_known_se3_or_sim3_transform(with_scale: bool) -> None:
    rng = np.random.default_rng(3)
    truth = boat_truth()
    R = random_rotation(rng)
    t = np.array([0.7, -1.3, 0.4])
    s = 1.7 if with_scale else 1.0
    # estimate = inverse transform of the truth, so aligning must find (R, t, s).
    inv_positions = ((truth.positions_xyz - t) @ R) / s
    R_inv_q = quat_xyzw_from_rot(R.T)
    moved_truth = SimilarityTransform(R.T, np.zeros(3)).apply(truth)
    estimate = Trajectory(truth.stamps_ns, inv_positions, moved_truth.orientations_quat_xyzw)
    assert R_inv_q.shape == (4,)
    aligned, transform = align(estimate, truth, Alignment.SIM3 if with_scale else Alignment.SE3)
    np.testing.assert_allclose(transform.rotation, R, atol=1e-10)
    np.testing.assert_allclose(transform.translation_m, t, atol=1e-10)
    assert transform.scale == pytest.approx(s, abs=1e-10)
    errors = absolute_pose_errors(aligned, truth)
    assert errors.translation.max < 1e-9
    assert errors.rotation.max < 1e-6


def test_yaw_alignment_recovers_a_known_heading_and_translation() -> None:
    truth = boat_truth()
    yaw, t = 0.8, np.array([0.25, -0.5, 0.03])
    R = rot_z(yaw)
    estimate = Trajectory(truth.stamps_ns, (truth.positions_xyz - t) @ R,
                          SimilarityTransform(R.T, np.zeros(3)).apply(truth)
                          .orientations_quat_xyzw)
    transform = yaw_alignment(estimate.positions_xyz, truth.positions_xyz)
    assert transform.yaw_rad == pytest.approx(yaw, abs=1e-12)
    np.testing.assert_allclose(transform.translation_m, t, atol=1e-12)
    aligned, _ = align(estimate, truth, Alignment.SE2)
    assert absolute_pose_errors(aligned, truth).translation.max < 1e-12


def test_yaw_alignment_leaves_roll_and_pitch_errors_in_place() -> None:
    truth = boat_truth()
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(0.1), -np.sin(0.1)],
                     [0.0, np.sin(0.1), np.cos(0.1)]])
    tilted = SimilarityTransform(tilt, np.zeros(3)).apply(truth)
    _, transform = align(tilted, truth, Alignment.SE2)
    assert np.allclose(transform.rotation[2], [0.0, 0.0, 1.0])


def test_no_alignment_is_the_default_and_changes_nothing() -> None:
    truth = boat_truth(duration_s=3.0)
    shifted = Trajectory(truth.stamps_ns, truth.positions_xyz + np.array([0.1, 0.0, 0.0]),
                         truth.orientations_quat_xyzw)
    result = evaluate(shifted, truth)
    assert result.alignment is Alignment.NONE
    assert result.ape.translation.rmse == pytest.approx(0.1, abs=1e-12)


def test_time_offset_search_recovers_a_known_shift() -> None:
    truth = boat_truth(duration_s=30.0, rate_hz=30.0)
    shift_s = 0.137
    # The estimate's clock runs 0.137 s behind the truth's: t_ref = t_est + 0.137.
    sampled, _ = interpolate_trajectory(truth, truth.stamps_ns[10:-10:2])
    estimate = Trajectory(sampled.stamps_ns - round(shift_s * 1e9), sampled.positions_xyz,
                          sampled.orientations_quat_xyzw)
    result = evaluate(estimate, truth, t_offset_s=None)
    assert result.association.t_offset_s == pytest.approx(shift_s, abs=2e-4)
    assert result.t_offset_estimated
    assert result.ape.translation.rmse < 1e-3


def test_error_stats_are_the_seven_statistics_with_population_std() -> None:
    stats = ErrorStats.from_errors(np.array([1.0, 2.0, 3.0, 6.0]))
    assert stats.as_dict() == {"rmse": pytest.approx(np.sqrt(12.5)), "mean": 3.0,
                               "median": 2.5, "std": pytest.approx(np.sqrt(3.5)), "min": 1.0,
                               "max": 6.0, "sse": 50.0}


def test_error_stats_of_nothing_is_an_error() -> None:
    with pytest.raises(TrajectoryError):
        ErrorStats.from_errors(np.array([]))


def test_rotation_angle_is_accurate_for_tiny_and_near_half_turn_angles() -> None:
    for angle in (1e-9, 1e-4, 1.0, np.pi - 1e-6):
        R = rot_z(angle)[None]
        assert rotation_angle_rad(R)[0] == pytest.approx(angle, rel=1e-9)


def test_ape_rotation_is_the_angle_between_reference_and_estimate() -> None:
    truth = boat_truth(duration_s=2.0)
    turned = SimilarityTransform(rot_z(np.radians(3.0)), np.zeros(3)).apply(truth)
    # Rotating the whole trajectory about map z also moves the positions; reset them.
    estimate = Trajectory(truth.stamps_ns, truth.positions_xyz, turned.orientations_quat_xyzw)
    errors = absolute_pose_errors(estimate, truth)
    np.testing.assert_allclose(errors.rotation_deg, 3.0, atol=1e-9)
    assert errors.translation.max == 0.0


def test_rpe_of_a_rigidly_moved_trajectory_is_zero() -> None:
    truth = boat_truth(duration_s=5.0)
    moved = SimilarityTransform(random_rotation(np.random.default_rng(1)),
                                np.array([3.0, 1.0, -2.0])).apply(truth)
    rpe = relative_pose_errors(moved, truth, 5)
    assert rpe.translation.max < 1e-12
    assert rpe.rotation.max < 1e-6


def test_rpe_in_metres_pairs_poses_a_path_length_apart() -> None:
    truth = boat_truth(duration_s=20.0)
    estimate = noisy_copy(truth, np.random.default_rng(2))
    rpe = relative_pose_errors(estimate, truth, 0.5, DeltaUnit.METRES)
    assert 10 < len(rpe) < len(truth) // 5


def test_rpe_delta_that_leaves_no_pair_is_an_error() -> None:
    truth = boat_truth(duration_s=1.0)
    with pytest.raises(TrajectoryError, match="no pose pairs"):
        relative_pose_errors(truth, truth, 1000, DeltaUnit.METRES)


def test_segment_errors_measure_drift_as_a_percentage_of_length() -> None:
    # A straight run with a 2 % scale drift: a sub-trajectory of length L ends 0.02 L off.
    truth = _linear_motion(np.arange(0.0, 20.0, 1 / 30))
    truth = Trajectory(truth.stamps_ns, truth.positions_xyz,
                       np.tile([0.0, 0.0, 0.0, 1.0], (len(truth), 1)))
    drifted = Trajectory(truth.stamps_ns, truth.positions_xyz * 1.02,
                         truth.orientations_quat_xyzw)
    lengths = segment_lengths_from_fractions(truth, (0.1, 0.2, 0.5))
    segments = segment_errors(drifted, truth, lengths)
    assert [s.length_m for s in segments] == pytest.approx(lengths)
    for segment in segments:
        assert segment.translation_percent.median == pytest.approx(2.0, rel=0.02)
        assert segment.rotation_deg.max < 1e-6


def test_max_1s_window_is_the_worst_windowed_rms() -> None:
    stamps = np.round(np.arange(0.0, 10.0, 0.1) * 1e9).astype(np.int64)
    errors = np.full(len(stamps), 0.01)
    errors[50:55] = 0.5  # a half-second flip jump at t = 5 s
    # The worst 1 s window holds the five jump samples and five normal ones.
    expected = np.sqrt((5 * 0.5**2 + 5 * 0.01**2) / 10)
    assert max_window_rms(stamps, errors) == pytest.approx(expected, rel=1e-12)
    assert ErrorStats.from_errors(errors).rmse < expected


def test_max_1s_window_of_a_run_shorter_than_a_second_is_its_rms() -> None:
    stamps = np.array([0, 100_000_000, 200_000_000], dtype=np.int64)
    assert max_window_rms(stamps, np.array([3.0, 4.0, 0.0])) == pytest.approx(np.sqrt(25 / 3))


def test_held_out_scoring_drops_poses_inside_fused_intervals() -> None:
    truth = boat_truth(duration_s=10.0)
    estimate = noisy_copy(truth, np.random.default_rng(5))
    t0 = int(truth.stamps_ns[0])
    fused = [(t0, t0 + 3_000_000_000), (t0 + 6_000_000_000, t0 + 7_000_000_000)]
    mask = held_out_mask(truth.stamps_ns, fused)
    result = evaluate(estimate, truth, fused_intervals_ns=fused)
    assert result.held_out == int(mask.sum()) == result.matched_poses
    assert result.matched_poses == pytest.approx(0.6 * len(truth), abs=3)
    assert not np.any(held_out_mask(result.ape.stamps_ns, fused) == 0)


def test_evaluation_as_dict_has_the_metrics_json_keys() -> None:
    truth = boat_truth(duration_s=5.0)
    result = evaluate(noisy_copy(truth, np.random.default_rng(0)), truth,
                      segment_lengths_m=[0.5])
    out = result.as_dict()
    for key in ("matched_poses", "ape_translation_m", "ape_rotation_deg",
                "max_error_1s_window_m", "rpe_translation_m", "t_offset_s", "segments"):
        assert key in out
    assert set(out["ape_translation_m"]) == {"rmse", "mean", "median", "std", "min", "max",
                                             "sse"}


def test_rotation_matrices_match_gtsam() -> None:
    truth = boat_truth(duration_s=1.0)
    ours = rotation_matrices(truth.orientations_quat_xyzw)
    for k in range(0, len(truth), 7):
        np.testing.assert_allclose(ours[k], truth.pose(k).rotation().matrix(), atol=1e-14)


def test_association_with_no_overlap_is_a_one_line_error() -> None:
    truth = boat_truth(duration_s=2.0)
    late = Trajectory(truth.stamps_ns + 100_000_000_000, truth.positions_xyz,
                      truth.orientations_quat_xyzw)
    with pytest.raises(TrajectoryError, match="no estimate pose lies within the reference"):
        associate(late, truth)


def test_heading_error_is_the_wrapped_yaw_difference_and_ignores_roll() -> None:
    truth = boat_truth(duration_s=2.0, wobble=False)
    yawed = SimilarityTransform(rot_z(np.radians(179.0)), np.zeros(3)).apply(truth)
    rolled_R = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(0.2), -np.sin(0.2)],
                         [0.0, np.sin(0.2), np.cos(0.2)]])
    rolled_q = np.array([quat_xyzw_from_rot(truth.pose(k).rotation().matrix() @ rolled_R)
                         for k in range(len(truth))])
    yaw_errors = absolute_pose_errors(
        Trajectory(truth.stamps_ns, truth.positions_xyz, yawed.orientations_quat_xyzw), truth)
    roll_errors = absolute_pose_errors(
        Trajectory(truth.stamps_ns, truth.positions_xyz, rolled_q), truth)
    assert yaw_errors.heading_deg is not None and roll_errors.heading_deg is not None
    np.testing.assert_allclose(yaw_errors.heading_deg, 179.0, atol=1e-9)
    assert roll_errors.heading_deg.max() < 1e-9
    np.testing.assert_allclose(roll_errors.rotation_deg, np.degrees(0.2), atol=1e-9)


def test_evaluation_records_the_fused_intervals_it_left_out() -> None:
    truth = boat_truth(duration_s=6.0)
    t0 = int(truth.stamps_ns[0])
    fused = [(t0, t0 + 2_000_000_000)]
    out = evaluate(noisy_copy(truth, np.random.default_rng(8)), truth,
                   fused_intervals_ns=fused).as_dict()
    assert out["fused_intervals_ns"] == [[t0, t0 + 2_000_000_000]]
    assert out["held_out_poses"] == out["matched_poses"]
