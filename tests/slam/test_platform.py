"""The platform model: boat.yaml's base height and surface-prior sigmas, and the
water / ground / free choice (development seeds)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from slam import EstimatorConfig, Platform, make_estimator
from slam.factors import surface_height_factor
from slam.platform import load_platform
from slam.runner import feed_run
from slam.synthetic import SyntheticConfig, make_run
from tags.errors import ConfigError


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "boat.yaml"
    path.write_text(text)
    return path


def test_boat_yaml_gives_platform_base_height_and_surface_sigmas(tmp_path) -> None:
    settings = load_platform(_write(tmp_path, "platform: ground\nbase_height_m: 0.03\n"
                                    "surface_prior: {heave_sigma_m: 0.02, tilt_sigma_rad: 0.1}\n"))
    assert settings.platform is Platform.GROUND
    assert settings.base_height_m == pytest.approx(0.03)
    assert settings.heave_sigma_m == pytest.approx(0.02)
    assert settings.tilt_sigma_rad == pytest.approx(0.1)
    defaults = load_platform(_write(tmp_path, "mass: 2.2\n"))
    assert defaults.platform is Platform.WATER and defaults.base_height_m == 0.0


def test_a_bad_platform_names_the_file_and_field(tmp_path) -> None:
    with pytest.raises(ConfigError, match="platform"):
        load_platform(_write(tmp_path, "platform: boat\n"))


def test_a_cli_flag_overrides_boat_yaml(layout, camera, rig, tmp_path) -> None:
    settings = load_platform(_write(tmp_path, "platform: water\nbase_height_m: 0.03\n"))
    config = settings.apply(EstimatorConfig(layout=layout, camera=camera, rig=rig),
                            Platform.FREE)
    assert config.platform is Platform.FREE and not config.surface_prior
    assert config.base_height_m == pytest.approx(0.03)


def test_surface_height_factor_jacobian_matches_numerical() -> None:
    from gtsam.utils.numerical_derivative import numericalDerivative11

    config = EstimatorConfig(layout=None, camera=None, rig=None,  # type: ignore[arg-type]
                             base_height_m=0.03)
    key_w = gtsam.symbol("w", 0)
    factor = surface_height_factor(X(0), key_w, config)
    T = gtsam.Pose3(gtsam.Rot3.Ypr(0.4, 0.2, -0.1), np.array([1.0, 2.0, 0.1]))

    def whitened(pose: gtsam.Pose3) -> np.ndarray:
        values = gtsam.Values()
        values.insert(X(0), pose)
        values.insert(key_w, np.array([0.02]))
        return np.asarray(factor.whitenedError(values))

    values = gtsam.Values()
    values.insert(X(0), T)
    values.insert(key_w, np.array([0.02]))
    # e = (0.1 - 0.02 - 0.03) / 0.01
    assert whitened(T)[0] == pytest.approx(5.0)
    analytic = factor.linearize(values).jacobian()[0][:, :6]
    assert np.allclose(analytic, numericalDerivative11(whitened, T, 1e-6), atol=1e-6)


def _z_bias_m(estimator, run) -> float:
    trajectory = feed_run(estimator, run)
    truth = {p.stamp_ns: p.T_map_base for p in run.truth}
    dz = [trajectory.pose(i).translation()[2] - truth[int(s)].translation()[2]
          for i, s in enumerate(trajectory.stamps_ns) if int(s) in truth]
    return float(np.mean(dz[15:]))


@pytest.fixture(scope="module")
def raised_pose_run(layout, camera, rig):
    # base_link 3 cm above the waterline, tags as poses only (weak in height).
    run = make_run(layout, camera, rig, SyntheticConfig(duration_s=8.0, seed=4,
                                                        base_height_m=0.03))
    return run


@pytest.mark.parametrize("settings, worst_m", [
    ({}, None),  # the old model: base_link held at the waterline
    ({"base_height_m": 0.03}, 0.004),
    ({"water_plane_sigma_m": 0.1}, 0.004),
    ({"platform": Platform.FREE}, 0.004),
])
def test_the_configured_base_height_removes_the_height_bias(
        layout, camera, rig, raised_pose_run, settings, worst_m) -> None:
    from slam import TagFactorKind

    config = EstimatorConfig(layout=layout, camera=camera, rig=rig,
                             tag_factor=TagFactorKind.POSE, **settings)
    bias = _z_bias_m(make_estimator("fg", config), raised_pose_run)
    if worst_m is None:
        assert bias < -0.01  # pulled toward z = 0
    else:
        assert abs(bias) < worst_m


def test_free_platform_follows_a_hand_held_camera_that_water_prior_pulls_down(
        layout, camera, rig) -> None:
    # A camera carried 40 cm above the water plane with 20 deg of pitch: the water
    # prior fights it, the free platform does not.
    from slam import synthetic

    offset = gtsam.Pose3(gtsam.Rot3.Ypr(0.0, 0.35, 0.0), np.array([0.0, 0.0, 0.4]))
    original = synthetic.boat_pose_at
    try:
        synthetic.boat_pose_at = lambda t: original(t).compose(offset)  # type: ignore[assignment]
        run = make_run(layout, camera, rig, SyntheticConfig(duration_s=6.0, seed=5))
    finally:
        synthetic.boat_pose_at = original  # type: ignore[assignment]
    base = EstimatorConfig(layout=layout, camera=camera, rig=rig)
    errors = {}
    for platform in (Platform.WATER, Platform.FREE):
        trajectory = feed_run(make_estimator("fg", replace(base, platform=platform)), run)
        truth = {p.stamp_ns: p.T_map_base for p in run.truth}
        errors[platform] = max(np.linalg.norm(trajectory.pose(i).translation()
                                              - truth[int(s)].translation())
                               for i, s in enumerate(trajectory.stamps_ns)
                               if int(s) in truth and s > 1e9)
    assert errors[Platform.FREE] < 0.01
    assert errors[Platform.WATER] > 3 * errors[Platform.FREE]


@pytest.mark.parametrize("seed", [3, 7])
def test_fg_with_the_surface_height_as_a_variable_runs_to_the_end(layout, camera, rig,
                                                                  seed) -> None:
    # slam.smoother.FixedLagSmoother lost the newest pose from iSAM2's delta on these
    # runs when the surface-height key is refreshed every keyframe (this stop's merge;
    # the benchmark found it); that variant keeps gtsam's smoother until it is understood.
    from slam import TagFactorKind

    run = make_run(layout, camera, rig, SyntheticConfig(duration_s=8.0, seed=seed,
                                                        base_height_m=0.03))
    config = EstimatorConfig(layout=layout, camera=camera, rig=rig,
                             tag_factor=TagFactorKind.POSE, water_plane_sigma_m=0.1)
    assert abs(_z_bias_m(make_estimator("fg", config), run)) < 0.004
