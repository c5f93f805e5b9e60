"""The factor-graph core: calibrations, corner and pose factors, boat priors, gating."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X
from gtsam.utils.numerical_derivative import numericalDerivative11

from slam.config import EstimatorConfig, GpsOrigin, RobustKernel
from slam.factors import (
    base_pose_from_tag,
    calibration_of,
    choose_branch,
    corner_noise,
    corner_projection_factor,
    map_position_from_geodetic,
    pose_innovation,
    pose_measurement_sigmas,
    robust_noise,
    tilt_from_specific_force,
    truth_fused_at,
    water_surface_prior,
)
from slam.synthetic import boat_pose_at, observe_frame
from tags.camera import CameraModel
from tags.types import CameraInfo, TagObservation, TagPoseSolution


def _config(layout, camera, rig, **kw) -> EstimatorConfig:
    return EstimatorConfig(layout=layout, camera=camera, rig=rig, **kw)


def test_fisheye_calibration_projects_like_the_camera_model(camera) -> None:
    calibration = calibration_of(camera)
    points = np.array([[0.1, -0.2, 1.0], [1.5, 0.4, 1.0], [-0.8, 0.9, 0.5]])
    expected = camera.project(points)
    for p, px in zip(points, expected):
        cam = gtsam.PinholePoseCal3Fisheye(gtsam.Pose3(), calibration)
        assert np.allclose(cam.project(p), px, atol=1e-6)


def test_plumb_bob_calibration_projects_like_the_camera_model() -> None:
    info = CameraInfo(640, 480, np.array([[500.0, 0, 320], [0, 505.0, 240], [0, 0, 1]]),
                      np.array([-0.2, 0.05, 0.001, -0.002, 0.0]), "plumb_bob")
    camera = CameraModel(info)
    calibration = calibration_of(camera)
    points = np.array([[0.1, -0.2, 1.0], [0.4, 0.3, 1.0]])
    for p, px in zip(points, camera.project(points)):
        cam = gtsam.PinholeCameraCal3DS2(gtsam.Pose3(), calibration)
        assert np.allclose(cam.project(p), px, atol=1e-6)


def test_corner_factor_is_zero_at_truth_and_its_jacobian_matches_numerical(
        layout, camera, rig) -> None:
    T_map_base = boat_pose_at(3.0)
    spec = layout.tags[1]
    corner_map = spec.corners_map()[0]
    T_map_cam = T_map_base.compose(rig.T_base_cam)
    pixel = camera.project(T_map_cam.transformTo(corner_map).reshape(1, 3))[0]
    factor = corner_projection_factor(pixel, corner_noise(1.0, RobustKernel.NONE, 1.0), X(0),
                                      L(0), calibration_of(camera), rig.T_base_cam)
    values = gtsam.Values()
    values.insert(X(0), T_map_base)
    values.insert(L(0), corner_map)
    assert np.allclose(factor.unwhitenedError(values), 0.0, atol=1e-6)

    def error_of(T: gtsam.Pose3) -> np.ndarray:
        v = gtsam.Values()
        v.insert(X(0), T)
        v.insert(L(0), corner_map)
        return np.asarray(factor.unwhitenedError(v))

    perturbed = T_map_base.retract(np.array([0.01, -0.02, 0.01, 0.02, 0.01, -0.01]))
    numerical = numericalDerivative11(error_of, perturbed, 1e-6)
    v = gtsam.Values()
    v.insert(X(0), perturbed)
    v.insert(L(0), corner_map)
    analytic = factor.linearize(v).jacobian()[0][:, :6]
    assert np.allclose(analytic, numerical, atol=1e-3 * np.abs(numerical).max())


def test_tag_pose_measurement_recovers_the_base_pose(layout, rig) -> None:
    T_map_base = boat_pose_at(7.0)
    spec = layout.tags[2]
    T_cam_tag = T_map_base.compose(rig.T_base_cam).between(spec.T_map_tag)
    recovered = base_pose_from_tag(spec.T_map_tag, T_cam_tag, rig.T_base_cam)
    assert np.allclose(pose_innovation(T_map_base, recovered), 0.0, atol=1e-9)


def test_pose_noise_grows_with_range_and_obliquity(layout, camera, rig) -> None:
    config = _config(layout, camera, rig)
    near = pose_measurement_sigmas(0.5, 0.15, 0.0, config)
    far = pose_measurement_sigmas(2.5, 0.15, 0.0, config)
    oblique = pose_measurement_sigmas(0.5, 0.15, math.radians(60), config)
    assert np.all(far > near) and np.all(oblique > near)


def _observation_with_solutions(obs: TagObservation, order: tuple[int, ...]) -> TagObservation:
    from dataclasses import replace

    return replace(obs, solutions=tuple(obs.solutions[i] for i in order))


def test_branch_choice_takes_the_branch_consistent_with_the_prediction(
        layout, camera, rig) -> None:
    config = _config(layout, camera, rig, max_ambiguity_ratio=1.1)
    rng = np.random.default_rng(0)
    T_map_base = boat_pose_at(2.0)
    frame = observe_frame(0, T_map_base, layout, camera, rig, rng, 0.3)
    two = [o for o in frame if len(o.solutions) == 2]
    assert two
    P = np.diag([0.02**2] * 3 + [0.02**2] * 3)
    for obs in two:
        spec = layout.tags[obs.tag_id]
        right = choose_branch(obs, spec.T_map_tag, rig.T_base_cam, T_map_base, P, config)
        errors = [np.linalg.norm(pose_innovation(T_map_base, base_pose_from_tag(
            spec.T_map_tag, s.T_cam_tag, rig.T_base_cam))[3:]) for s in obs.solutions]
        if min(errors) < 0.05 and max(errors) > 0.3:
            swapped = choose_branch(_observation_with_solutions(obs, (1, 0)), spec.T_map_tag,
                                    rig.T_base_cam, T_map_base, P, config)
            assert right.T_map_base is not None and swapped.T_map_base is not None
            assert np.allclose(right.T_map_base.translation(),
                               swapped.T_map_base.translation())
            assert swapped.index == 1 - right.index


def test_pose_only_flipped_solution_fails_the_gate(layout, camera, rig) -> None:
    config = _config(layout, camera, rig)
    spec = layout.tags[1]
    T_map_base = boat_pose_at(4.0)
    T_flipped = T_map_base.compose(gtsam.Pose3(gtsam.Rot3.Yaw(0.4), np.array([0.3, 0.2, 0])))
    T_cam_tag = T_flipped.compose(rig.T_base_cam).between(spec.T_map_tag)
    obs = TagObservation(0, 1, np.zeros((4, 2)), spec.size_m,
                         (TagPoseSolution(T_cam_tag, 0.0),), corners_measured=False)
    P = np.diag([0.01**2] * 3 + [0.02**2] * 3)
    choice = choose_branch(obs, spec.T_map_tag, rig.T_base_cam, T_map_base, P, config)
    assert choice.T_map_base is None and not choice.ambiguous


@pytest.mark.parametrize("kernel", list(RobustKernel))
def test_robust_kernels_downweight_large_residuals(kernel: RobustKernel) -> None:
    base = gtsam.noiseModel.Isotropic.Sigma(2, 1.0)
    noise = robust_noise(base, kernel, 2.0)
    factor = gtsam.PriorFactorPoint2(0, np.zeros(2), noise)
    values = gtsam.Values()
    values.insert(0, np.array([50.0, 0.0]))
    quadratic = 0.5 * 50.0**2
    if kernel is RobustKernel.NONE:
        assert factor.error(values) == pytest.approx(quadratic)
    else:
        assert factor.error(values) < 0.2 * quadratic


def test_water_prior_holds_height_and_tilt_but_not_position_or_heading(
        layout, camera, rig) -> None:
    config = _config(layout, camera, rig)
    T_pred = gtsam.Pose3(gtsam.Rot3.Ypr(2.0, 0.0, 0.0), np.array([1.0, -0.5, 0.0]))
    factor = water_surface_prior(X(0), T_pred, config)

    def error(T: gtsam.Pose3) -> float:
        v = gtsam.Values()
        v.insert(X(0), T)
        return float(factor.error(v))

    moved = gtsam.Pose3(gtsam.Rot3.Ypr(2.1, 0.0, 0.0), np.array([1.3, -0.2, 0.0]))
    raised = gtsam.Pose3(T_pred.rotation(), np.array([1.0, -0.5, 0.03]))
    tilted = gtsam.Pose3(gtsam.Rot3.Ypr(2.0, math.radians(6), 0.0), T_pred.translation())
    assert error(moved) < 0.01
    assert error(raised) > 4.0 and error(tilted) > 1.0

    def whitened(T: gtsam.Pose3) -> np.ndarray:
        v = gtsam.Values()
        v.insert(X(0), T)
        return np.asarray(factor.whitenedError(v))

    numerical = numericalDerivative11(whitened, raised, 1e-6)
    v = gtsam.Values()
    v.insert(X(0), raised)
    analytic = factor.linearize(v).jacobian()[0]
    assert np.allclose(analytic, numerical, atol=1e-4 * max(1.0, np.abs(numerical).max()))


def test_specific_force_at_rest_gives_roll_and_pitch() -> None:
    R = gtsam.Rot3.Ypr(0.3, math.radians(4), math.radians(-2))
    f = R.matrix().T @ np.array([0, 0, 9.80665])
    roll, pitch = tilt_from_specific_force(f)
    assert roll == pytest.approx(math.radians(-2), abs=1e-9)
    assert pitch == pytest.approx(math.radians(4), abs=1e-9)


def test_geodetic_fix_maps_east_to_map_x_when_x_bears_east() -> None:
    origin = GpsOrigin(48.0, -123.0, 10.0, map_x_bearing_deg=90.0)
    east = map_position_from_geodetic(48.0, -123.0 + 1e-4, 11.0, origin)
    north = map_position_from_geodetic(48.0 + 1e-4, -123.0, 10.0, origin)
    assert east[0] > 7.0 and abs(east[1]) < 1e-6 and east[2] == pytest.approx(1.0)
    assert north[1] > 11.0 and abs(north[0]) < 1e-6


def test_truth_is_fused_in_alternate_segments() -> None:
    s = 1_000_000_000
    assert truth_fused_at(0, 0, 10.0) and truth_fused_at(9 * s, 0, 10.0)
    assert not truth_fused_at(11 * s, 0, 10.0) and truth_fused_at(21 * s, 0, 10.0)
    assert truth_fused_at(11 * s, 0, None)


def test_lens_with_k3_uses_undistorted_pinhole_corners_that_project_consistently() -> None:
    from slam.factors import corner_camera

    info = CameraInfo(1280, 1024, np.array([[1506.9, 0, 641.2], [0, 1506.3, 524.5], [0, 0, 1]]),
                      np.array([-0.233, 0.218, 1e-4, -1e-4, -0.0913]), "plumb_bob")
    camera = CameraModel(info)
    lens = corner_camera(camera)
    assert lens.undistort
    points = np.array([[0.3, -0.2, 1.0], [-0.35, 0.25, 1.0]])
    measured = lens.measurement_px(camera.project(points))
    factor = corner_projection_factor(measured[0], corner_noise(1.0, RobustKernel.NONE, 1.0),
                                      X(0), L(0), lens.calibration)
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3())
    values.insert(L(0), points[0])
    assert np.allclose(factor.unwhitenedError(values), 0.0, atol=1e-6)


def test_mirror_branch_of_a_flipped_pose_only_tag_recovers_the_true_pose(
        layout, camera, rig) -> None:
    from dataclasses import replace

    from slam.factors import with_mirror_branch
    from tags.frames import tag_corners_in_tag_frame

    T_map_base = boat_pose_at(6.5)
    rng = np.random.default_rng(3)
    checked = 0
    for obs in observe_frame(0, T_map_base, layout, camera, rig, rng, 0.3):
        if len(obs.solutions) < 2:
            continue
        spec = layout.tags[obs.tag_id]
        errors = [np.linalg.norm(pose_innovation(T_map_base, base_pose_from_tag(
            spec.T_map_tag, s.T_cam_tag, rig.T_base_cam))[3:]) for s in obs.solutions]
        if not (min(errors) < 0.05 and max(errors) > 0.2):
            continue
        wrong = obs.solutions[int(np.argmax(errors))]
        corners = camera.project(np.array([wrong.T_cam_tag.transformFrom(p)
                                           for p in tag_corners_in_tag_frame(obs.size_m)]))
        alvar = replace(obs, corners_px=corners, corners_measured=False,
                        solutions=(TagPoseSolution(wrong.T_cam_tag, 0.0),))
        both = with_mirror_branch(alvar, camera)
        assert len(both.solutions) == 2 and both.ambiguity_ratio == pytest.approx(1.0)
        mirror = base_pose_from_tag(spec.T_map_tag, both.solutions[1].T_cam_tag, rig.T_base_cam)
        assert np.linalg.norm(pose_innovation(T_map_base, mirror)[3:]) < 0.1
        checked += 1
    assert checked > 0
