"""The factor-graph estimator against synthetic truth, with and without injected flips."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from slam import ESTIMATORS, EstimatorConfig, Mode, RejectReason, TagFactorKind, make_estimator
from slam.errors import EstimatorError
from slam.runner import feed_run, score_against_truth
from slam.synthetic import SyntheticConfig, SyntheticRun, make_run
from tags.camera import CameraModel
from tags.pose import project_tag_corners
from tags.types import TruthPose


def _config(layout, camera, rig, **kw) -> EstimatorConfig:
    return EstimatorConfig(layout=layout, camera=camera, rig=rig, **kw)


def _flipped_errors(name, config, run):
    estimator = make_estimator(name, config)
    errors = score_against_truth(feed_run(estimator, run), run, skip_s=1.0)
    flipped = np.isin(errors.stamps_ns.astype(np.int64), np.array(sorted(run.flipped_stamps_ns)))
    return errors, flipped, estimator


def test_registry_names_the_three_estimators() -> None:
    assert set(ESTIMATORS) == {"fg", "ekf", "pnp"}


def test_unknown_estimator_name_is_an_estimator_error(layout, camera, rig) -> None:
    with pytest.raises(EstimatorError, match="unknown estimator"):
        make_estimator("kalman9000", _config(layout, camera, rig))


def test_corner_factors_track_synthetic_truth_within_two_centimetres(
        layout, camera, rig, clean_run) -> None:
    estimator = make_estimator("fg", _config(layout, camera, rig))
    errors = score_against_truth(feed_run(estimator, clean_run), clean_run, skip_s=1.0)
    assert errors.rmse_m() < 0.01
    assert errors.max_m() < 0.03
    assert errors.heading_rmse_deg() < 0.5
    assert len(estimator.history) == len(clean_run.frames)
    assert estimator.history.accepted_total() > 0


def test_pose_factors_track_synthetic_truth_within_three_centimetres(
        layout, camera, rig, clean_run) -> None:
    config = _config(layout, camera, rig, tag_factor=TagFactorKind.POSE)
    errors = score_against_truth(feed_run(make_estimator("fg", config), clean_run),
                                 clean_run, skip_s=1.0)
    assert errors.rmse_m() < 0.03
    assert errors.heading_rmse_deg() < 1.0


def _wrong_branch_corners_and_a_duplicated_id(run: SyntheticRun,
                                               camera: CameraModel) -> SyntheticRun:
    """Return the swapped run with what the corner path consumes corrupted in flip episodes.

    Every tag's corners are re-projected from the wrong IPPE branch (what a detector
    reports for the mirror image of the tag: 0.7 px median, 3.3 px worst), and the first
    tag of each frame is misdecoded as the frame's second tag (a duplicated id, its corners
    tens to hundreds of pixels from where that id's corners are).
    """
    frames = []
    for stamp_ns, observations in run.frames:
        if stamp_ns in run.flipped_stamps_ns:
            observations = tuple(
                replace(o, corners_px=project_tag_corners(camera, o.best.T_cam_tag, o.size_m))
                if len(o.solutions) == 2 else o for o in observations)
            if len(observations) >= 2:
                observations = (replace(observations[0], tag_id=observations[1].tag_id),
                                *observations[1:])
        frames.append((stamp_ns, observations))
    return replace(run, frames=tuple(frames))


@pytest.mark.parametrize("kind", [
    TagFactorKind.CORNERS, TagFactorKind.POSE,
    pytest.param(TagFactorKind.BOTH, marks=pytest.mark.slow)])
def test_flipped_tag_solution_does_not_move_the_estimate(
        layout, camera, rig, clean_run, swapped_run, kind: TagFactorKind) -> None:
    """A flipped tag (wrong branch best; for corners, wrong-branch corners and a
    duplicated id) neither moves the estimate nor is accepted as a tag it is not."""
    config = _config(layout, camera, rig, tag_factor=kind)
    clean = score_against_truth(feed_run(make_estimator("fg", config), clean_run),
                                clean_run, skip_s=1.0)
    # Swapping the IPPE order leaves corners untouched: on the corner path it would be
    # the clean run again, so that path gets corrupted corners and ids instead.
    run = (_wrong_branch_corners_and_a_duplicated_id(swapped_run, camera)
           if kind is TagFactorKind.CORNERS else swapped_run)
    errors, flipped, estimator = _flipped_errors("fg", config, run)
    assert flipped.sum() > 30
    if kind is TagFactorKind.CORNERS:
        # Clean: 4.4 mm worst, 1.9 mm RMSE; without the robust kernel 10 cm worst.
        assert errors.translation_m[flipped].max() < 0.012
        assert errors.rmse_m() < clean.rmse_m() + 0.002
        # 41 of the 60 duplicated ids fall outside the corner gate (the rest are close
        # enough to the tag they claim to be that the robust kernel absorbs them).
        rejected = estimator.history.rejected_counts()
        assert rejected.get(RejectReason.REPROJECTION.value, 0) >= 30
        return
    # The wrong branch reported as best for seconds at a time changes nothing.
    assert errors.translation_m[flipped].max() < 0.03
    assert errors.rmse_m() < clean.rmse_m() + 0.01


def test_pose_only_flipped_poses_do_not_move_the_estimate_but_move_ekf_and_pnp(
        layout, camera, rig, alvar_run) -> None:
    config = _config(layout, camera, rig, tag_factor=TagFactorKind.POSE)
    fg, flipped, estimator = _flipped_errors("fg", config, alvar_run)
    ekf, ekf_flipped, _ = _flipped_errors("ekf", config, alvar_run)
    pnp, pnp_flipped, _ = _flipped_errors("pnp", config, alvar_run)
    # Every tag flipped for 1.5 s: the mirrored branch recovered from the synthesized
    # corners is taken instead, or the tag is rejected; never the jump.
    assert fg.translation_m[flipped].max() < 0.06
    assert fg.rmse_m() < 0.03
    assert ekf.translation_m[ekf_flipped].max() > 3 * fg.translation_m[flipped].max()
    assert pnp.translation_m[pnp_flipped].max() > 10 * fg.translation_m[flipped].max()
    corrected = sum(r.flips_corrected for r in estimator.history)
    rejected = estimator.history.rejected_counts().get(RejectReason.FLIP_BRANCH.value, 0)
    assert corrected > 50 and rejected > 0


def test_smoother_mode_is_at_least_as_good_as_online(layout, camera, rig, alvar_run) -> None:
    online = _config(layout, camera, rig, tag_factor=TagFactorKind.POSE)
    smoother = replace(online, mode=Mode.SMOOTHER)
    e_online = score_against_truth(feed_run(make_estimator("fg", online), alvar_run),
                                   alvar_run, skip_s=1.0)
    e_smooth = score_against_truth(feed_run(make_estimator("fg", smoother), alvar_run),
                                   alvar_run, skip_s=1.0)
    assert e_smooth.rmse_m() < e_online.rmse_m()
    assert e_smooth.max_m() < 0.05
    assert len(e_smooth.stamps_ns) == len(e_online.stamps_ns)


def test_camera_only_mode_tracks_without_imu(layout, camera, rig) -> None:
    run = make_run(layout, camera, rig, SyntheticConfig(duration_s=10.0, seed=4,
                                                        with_imu=False))
    config = _config(layout, camera, rig, use_imu=False)
    errors = score_against_truth(feed_run(make_estimator("fg", config), run), run, skip_s=0.5)
    assert errors.rmse_m() < 0.01


def test_lost_is_raised_after_lost_after_s_without_tags(layout, camera, rig, clean_run) -> None:
    estimator = make_estimator("fg", _config(layout, camera, rig, lost_after_s=0.5))
    blind_from = clean_run.frames[60][0]
    lost_at = []
    for stamp_ns, event in clean_run.events():
        if isinstance(event, tuple):
            report = estimator.add_tags(stamp_ns, event if stamp_ns < blind_from else ())
            lost_at.append((stamp_ns, report.lost))
        else:
            estimator.add_imu(event)
        if stamp_ns > blind_from + 2_000_000_000:
            break
    lost = [(s - blind_from) * 1e-9 for s, is_lost in lost_at if is_lost and s >= blind_from]
    assert lost and 0.45 < lost[0] < 0.65
    assert not any(is_lost for s, is_lost in lost_at[5:60])


def test_latest_predicts_between_frames_at_imu_rate(layout, camera, rig, clean_run) -> None:
    estimator = make_estimator("fg", _config(layout, camera, rig))
    truth = {t.stamp_ns: t.T_map_base for t in clean_run.truth}
    stamps = []
    for stamp_ns, event in clean_run.events():
        if isinstance(event, tuple):
            estimator.add_tags(stamp_ns, event)
        else:
            estimator.add_imu(event)
            latest = estimator.latest()
            if latest is not None:
                stamps.append(latest.stamp_ns)
        if stamp_ns > 5_000_000_000:
            break
    assert len(set(stamps)) > 10 * 15 * 4  # many more distinct stamps than frames
    from slam.synthetic import boat_pose_at

    latest = estimator.latest()
    assert latest is not None and latest.stamp_ns not in truth
    T_true = boat_pose_at(latest.stamp_ns * 1e-9)
    assert np.linalg.norm(latest.T_map_base.translation() - T_true.translation()) < 0.02


def test_truth_fusion_in_alternate_segments_reports_the_fused_stamps(
        layout, camera, rig, clean_run) -> None:
    config = _config(layout, camera, rig, fuse_truth=True, truth_fusion_segments_s=5.0)
    estimator = make_estimator("fg", config)
    for truth in clean_run.truth:
        estimator.add_truth(truth)
    feed_run(estimator, clean_run)
    fused = np.array(estimator.fused_truth_stamps_ns)  # type: ignore[attr-defined]
    t0 = clean_run.frames[0][0]
    segment = ((fused - t0) * 1e-9 // 5.0).astype(int)
    assert len(fused) > 100 and np.all(segment % 2 == 0)
    from slam.metrics import held_out_mask

    intervals = estimator.fused_truth_intervals_ns  # type: ignore[attr-defined]
    assert len(intervals) == 2
    held_out = held_out_mask(np.array([s for s, _ in clean_run.frames]), intervals)
    assert 0.25 < held_out.mean() < 0.6


def test_history_counts_unknown_tags_and_update_times(layout, camera, rig, clean_run) -> None:
    from tags.layout import TagLayout

    smaller = TagLayout(layout.family, {i: s for i, s in layout.tags.items() if i != 1})
    estimator = make_estimator("fg", _config(smaller, camera, rig))
    feed_run(estimator, clean_run)
    history = estimator.history
    assert history.rejected_counts().get("unknown_tag", 0) > 0
    assert np.all(history.update_ms() > 0)
    report = history[len(history) - 1]
    assert report.estimate is not None and np.all(np.isfinite(report.covariance_diag))
    assert report.covariance_diag[3] < 0.01**2


def test_truth_priors_are_ignored_unless_fusion_is_enabled(layout, camera, rig,
                                                            clean_run) -> None:
    import gtsam

    estimator = make_estimator("fg", _config(layout, camera, rig))
    for truth in clean_run.truth:
        estimator.add_truth(TruthPose(truth.stamp_ns, truth.T_map_base.compose(
            gtsam.Pose3(gtsam.Rot3(), np.array([1.0, 0.0, 0.0])))))
    errors = score_against_truth(feed_run(estimator, clean_run), clean_run, skip_s=1.0)
    assert errors.rmse_m() < 0.01


def test_batch_smoother_refines_the_whole_run(layout, camera, rig, alvar_run) -> None:
    online = _config(layout, camera, rig, tag_factor=TagFactorKind.POSE)
    batch = replace(online, mode=Mode.SMOOTHER, smoother_batch=True)
    e_online = score_against_truth(feed_run(make_estimator("fg", online), alvar_run),
                                   alvar_run, skip_s=1.0)
    e_batch = score_against_truth(feed_run(make_estimator("fg", batch), alvar_run),
                                  alvar_run, skip_s=1.0)
    assert e_batch.rmse_m() < e_online.rmse_m()
    assert e_batch.max_m() < 0.05


@pytest.mark.slow
def test_gps_fixes_bound_the_drift_while_no_tag_is_seen(layout, camera, rig,
                                                        clean_run) -> None:
    import math

    from slam import GpsOrigin
    from tags.types import GpsFix

    origin = GpsOrigin(48.0, -123.0, 0.0, map_x_bearing_deg=90.0)
    radius = 6378137.0

    def fix_at(truth) -> GpsFix:
        x, y, z = truth.T_map_base.translation()
        lat = origin.latitude_deg + math.degrees(y / radius)
        lon = origin.longitude_deg + math.degrees(x / (radius * math.cos(math.radians(48.0))))
        return GpsFix(truth.stamp_ns, lat, lon, z, np.eye(3) * 0.02**2)

    blind_after = 5_000_000_000
    results = {}
    for with_gps in (False, True):
        config = _config(layout, camera, rig, gps_origin=origin if with_gps else None)
        estimator = make_estimator("fg", config)
        truth_by_stamp = {t.stamp_ns: t for t in clean_run.truth}
        for stamp_ns, event in clean_run.events():
            if isinstance(event, tuple):
                estimator.add_gps(fix_at(truth_by_stamp[stamp_ns]))
                estimator.add_tags(stamp_ns, event if stamp_ns < blind_after else ())
            else:
                estimator.add_imu(event)
        errors = score_against_truth(estimator.finish(), clean_run, skip_s=1.0)
        results[with_gps] = errors.translation_m[errors.stamps_ns > 9e9].max()
    assert results[True] < 0.05 < results[False]


def test_smoother_mode_survives_gaps_between_frames(layout, camera, rig, clean_run) -> None:
    config = _config(layout, camera, rig, mode=Mode.SMOOTHER, lag_s=1.0)
    estimator = make_estimator("fg", config)
    fed = 0
    for stamp_ns, event in clean_run.events():
        if isinstance(event, tuple):
            # Every third frame, and nothing at all from 5 s to 8 s.
            if 5e9 <= stamp_ns < 8e9 or (stamp_ns // 66_666_667) % 3:
                continue
            estimator.add_tags(stamp_ns, event)
            fed += 1
        else:
            estimator.add_imu(event)
    trajectory = estimator.finish()
    assert len(trajectory) == fed
    errors = score_against_truth(trajectory, clean_run, skip_s=1.0)
    assert errors.rmse_m() < 0.05
