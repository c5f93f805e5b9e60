"""The thesis's controllers: angle conventions, force laws, registry and state records."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.controllers import (
    CONTROLLERS,
    ForwardAngleController,
    PathFollowingController,
    make_controller,
    path_following_terms,
)
from control.errors import ControlError
from control.state import PlanarState
from planning.path import circle_path, straight_path
from tags.frames import pose2d_to_pose3
from tags.types import StateEstimate

# Path along -x into the dock, like the final approach.
APPROACH = straight_path((2.0, 0.0), (0.0, 0.0))


def test_boat_right_of_the_path_sees_the_look_ahead_point_to_its_left() -> None:
    # Heading pi along the path; y > 0 is the boat's right when it faces -x.
    state = PlanarState(1.0, 0.1, math.pi)
    terms = path_following_terms(state, APPROACH, 0.3)
    assert terms.psi_rad == pytest.approx(math.pi) or terms.psi_rad == pytest.approx(-math.pi)
    assert terms.phi_rad == pytest.approx(math.pi + math.atan2(0.1, 0.3) - 2 * math.pi)
    assert terms.distance_m == pytest.approx(0.1)
    # Turning left (CCW) brings the boat back: positive torque.
    _, torque = PathFollowingController(k1=0.0, k2=1.0, k3=0.0).compute(state, APPROACH)
    assert torque > 0


def test_each_gain_multiplies_its_own_error_term() -> None:
    state = PlanarState(1.0, 0.0, math.pi - 0.2, r_radps=0.5)
    path = APPROACH
    assert PathFollowingController(1.0, 0.0, 0.0).compute(state, path)[1] == pytest.approx(0.2)
    assert PathFollowingController(0.0, 1.0, 0.0).compute(state, path)[1] == pytest.approx(0.2)
    assert PathFollowingController(0.0, 0.0, 2.0).compute(state, path)[1] == pytest.approx(-1.0)
    curve = circle_path((0.0, 0.0), 0.5)  # kappa = 2 / m
    on_curve = PlanarState(0.5, 0.0, math.pi / 2)
    _, torque = PathFollowingController(0.0, 0.0, 1.0).compute(on_curve, curve)
    assert torque == pytest.approx(2.0, rel=1e-2)


def test_forward_force_falls_with_distance_from_the_path() -> None:
    boat_law = PathFollowingController(approach_slowdown_m=0.0)
    sim_law = PathFollowingController(force_offset_m=1.0, approach_slowdown_m=0.0)
    on = PlanarState(1.5, 0.0, math.pi)
    off = PlanarState(1.5, 0.5, math.pi)
    assert boat_law.compute(on, APPROACH)[0] == pytest.approx(0.75 / 2.0)
    assert boat_law.compute(off, APPROACH)[0] == pytest.approx(0.75 / 2.5)
    assert sim_law.compute(on, APPROACH)[0] == pytest.approx(0.75 / 1.0)


def test_approach_regulator_brakes_near_and_past_the_end() -> None:
    law = PathFollowingController()
    fast_near_end = PlanarState(0.1, 0.0, math.pi, u_mps=0.4)
    assert law.compute(fast_near_end, APPROACH)[0] < 0
    past_end_moving = PlanarState(-0.05, 0.0, math.pi, u_mps=0.1)
    assert law.compute(past_end_moving, APPROACH)[0] < 0
    creeping = PlanarState(0.05, 0.0, math.pi, u_mps=0.0)
    assert law.compute(creeping, APPROACH)[0] > 0


def test_forward_angle_controller_drives_and_turns_toward_the_target() -> None:
    law = ForwardAngleController(k_p=0.5, k_psi=0.3)
    force, torque = law.compute(PlanarState(1.0, 0.0, math.pi - 0.1), APPROACH)
    assert force == pytest.approx(0.5 * math.cos(0.1))
    assert torque == pytest.approx(0.3 * 0.1)  # target is to the left: CCW
    force, _ = law.compute(PlanarState(1.0, 0.0, 0.0), APPROACH)
    assert force == 0.0  # target behind: turn, do not drive away


def test_registry_builds_controllers_by_name_and_checks_gains() -> None:
    assert set(CONTROLLERS) == {"path-following", "forward-angle"}
    pf = make_controller("path-following", (5.0, 2.0, 0.1), simulation_force=True)
    assert isinstance(pf, PathFollowingController)
    assert (pf.k1, pf.k2, pf.k3, pf.force_offset_m) == (5.0, 2.0, 0.1, 1.0)
    assert make_controller("forward-angle").name == "forward-angle"
    with pytest.raises(ControlError, match="3 gains"):
        make_controller("path-following", (1.0, 2.0))
    with pytest.raises(ControlError, match="unknown controller"):
        make_controller("pid")
    with pytest.raises(ControlError, match="finite"):
        make_controller("forward-angle", (math.nan, 1.0))


def test_state_estimate_becomes_a_planar_state_with_body_velocities() -> None:
    estimate = StateEstimate(stamp_ns=0, T_map_base=pose2d_to_pose3(1.0, 2.0, math.pi / 2),
                             velocity_map_mps=np.array([0.0, 0.3, 0.0]),
                             angular_velocity_base_radps=np.array([0.0, 0.0, 0.2]))
    state = PlanarState.from_state_estimate(estimate)
    assert (state.x_m, state.y_m, state.heading_rad) == pytest.approx((1.0, 2.0, math.pi / 2))
    assert (state.u_mps, state.v_mps, state.r_radps) == pytest.approx((0.3, 0.0, 0.2))
    np.testing.assert_allclose(PlanarState.from_array(state.to_array()).to_array(),
                               state.to_array())
