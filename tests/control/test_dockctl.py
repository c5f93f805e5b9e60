"""The default docking controller (control/dockctl.py): course control through the hull's slip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.boat import load_boat
from control.controllers import PathFollowingController, make_docking_controller
from control.dockctl import DockController
from control.health import Health
from control.state import PlanarState
from planning.path import Path, straight_path
from planning.world import default_dataset_dir
from tags.frames import wrap_angle

APPROACH = straight_path((1.5, 0.0), (0.0, 0.0))
BOAT = load_boat(default_dataset_dir() / "boat.yaml")


def _controller() -> DockController:
    controller = make_docking_controller("dock", BOAT, 0.05)
    assert isinstance(controller, DockController)
    return controller


def test_offset_boat_steers_its_course_back_through_a_heading_offset() -> None:
    # 5 cm left of the path (heading pi: left is -y), moving along it at cruise speed
    # with no sway: the bow must point right of the course (toward +y) so the flow on
    # the hull pushes the boat back, by the angle D2 V^2 sin^2(delta) = m a_n needs.
    controller = _controller()
    controller.compute(PlanarState(1.0, -0.05, math.pi, u_mps=0.15), APPROACH, 0.0)
    heading_ref = controller.debug[0]
    offset = float(wrap_angle(heading_ref - math.pi))
    g = controller.gains
    a_n = g.converge_1pm ** 2 * 0.05
    expected = math.asin(math.sqrt(BOAT.mass_kg * a_n / BOAT.drag[1]))
    assert offset == pytest.approx(-expected, abs=0.01)


def test_sideslipping_boat_is_steered_by_its_course_not_its_bow() -> None:
    # On the path, bow on the axis, but skidding sideways (v = 0.03 m/s toward -y): the
    # course is off the path, so the law turns the bow against the skid (toward +y).
    controller = _controller()
    controller.compute(PlanarState(1.0, 0.0, math.pi, u_mps=0.15, v_mps=0.03), APPROACH, 0.0)
    assert float(wrap_angle(controller.debug[0] - math.pi)) < -0.1


def test_boat_facing_away_turns_on_the_spot_first() -> None:
    controller = _controller()
    _, torque = controller.compute(PlanarState(1.2, 0.0, 0.0), APPROACH, 0.0)
    assert controller.debug[4] == 0.0
    assert abs(torque) == pytest.approx(controller.gains.max_torque_nm)


def test_sharp_corner_ahead_brakes_to_a_stop_on_it() -> None:
    # An L-shaped path: the corner at (1.0, 0) turns 90 deg, sharper than a moving hull.
    from planning.path import Path

    xs = np.concatenate([np.full(50, 1.0), np.linspace(1.0, 0.0, 101)])
    ys = np.concatenate([np.linspace(0.5, 0.01, 50), np.zeros(101)])
    heading = np.concatenate([np.full(50, -math.pi / 2), np.full(101, math.pi)])
    path = Path(xs, ys, heading)
    controller = _controller()
    controller.compute(PlanarState(1.0, 0.45, -math.pi / 2, u_mps=0.15), path, 0.0)
    far = controller.debug[4]
    controller.reset()
    controller.compute(PlanarState(1.0, 0.03, -math.pi / 2, u_mps=0.05), path, 0.0)
    assert far == pytest.approx(controller.gains.cruise_speed_mps)
    assert controller.debug[4] < 0.05


def test_lost_estimate_stops_then_backs_off() -> None:
    controller = _controller()
    state = PlanarState(0.5, 0.0, math.pi, u_mps=0.1)
    assert controller.compute(state, APPROACH, 0.0)[0] > 0
    assert controller.compute(state, APPROACH, 0.5, Health.LOST)[0] == 0.0
    later = 0.5 + controller.gains.back_off_after_s + 0.1
    assert controller.compute(state, APPROACH, later, Health.LOST)[0] < 0


def test_degraded_estimate_halves_the_speed_reference() -> None:
    state = PlanarState(1.2, 0.0, math.pi)
    ok, degraded = _controller(), _controller()
    ok.compute(state, APPROACH, 0.0)
    degraded.compute(state, APPROACH, 0.0, Health.DEGRADED)
    assert degraded.debug[4] == pytest.approx(0.5 * ok.debug[4])


def test_yaw_rate_noise_is_not_turned_into_torque() -> None:
    rng = np.random.default_rng(3)
    dock, thesis = _controller(), PathFollowingController()
    torques_dock, torques_thesis = [], []
    for k in range(200):
        state = PlanarState(1.0, 0.0, math.pi, u_mps=0.1, r_radps=float(rng.normal(0.0, 0.05)))
        torques_dock.append(dock.compute(state, APPROACH, 0.05 * k)[1])
        torques_thesis.append(thesis.compute(state, APPROACH)[1])
    assert np.std(torques_dock) < 0.015
    assert np.std(torques_dock) < 0.1 * np.std(torques_thesis)


def test_arrival_is_slow_and_stops_on_the_dock_point() -> None:
    # Closed loop on the plant (still water): in at 0.1 m/s from 0.3 m, the hold's
    # along-axis loop brakes, arrives slowly and stays on the dock point.
    from control.dynamics import base_to_cg, cg_to_base, step

    controller = _controller()
    state = base_to_cg(np.array([0.3, 0.0, math.pi, 0.1, 0.0, 0.0]), BOAT)
    arrival = []
    for k in range(round(15.0 / 0.05)):
        base = cg_to_base(state, BOAT)
        force, torque = controller.compute(PlanarState.from_array(base), APPROACH, k * 0.05)
        if abs(base[0]) < 0.05:
            arrival.append(abs(float(base[3])))
        for _ in range(10):
            state = step(state, np.array([force, 0.0, torque]), BOAT, 0.005)
    base = cg_to_base(state, BOAT)
    assert arrival and max(arrival) < 0.05
    assert math.hypot(base[0], base[1]) < 0.01
    assert abs(base[3]) < 0.01


def _hairpin() -> Path:
    # Out along y = 0 to x = 1.2, a U-turn, back along y = 0.01.
    out = np.linspace(0.0, 1.2, 121)
    back = np.linspace(1.2, 0.0, 121)[1:]
    return Path(np.concatenate([out, back]),
                np.concatenate([np.zeros_like(out), np.full_like(back, 0.01)]),
                np.concatenate([np.zeros_like(out), np.full_like(back, math.pi)]))


def test_progress_keeps_the_leg_being_followed_where_a_path_doubles_back() -> None:
    # Out along the axis, a hairpin at x = 1.2, back in along it: a boat on the way back
    # at x = 0.6 is nearer the outward leg, but the distance left is the return leg's.
    path = _hairpin()
    controller = _controller()
    for i, x in enumerate(np.linspace(1.25, 0.6, 66)):
        controller.compute(PlanarState(float(x), 0.004, math.pi, u_mps=0.1), path, 0.05 * i)
    remaining = controller.debug[3]
    assert remaining == pytest.approx(0.6, abs=0.02)


def test_a_boat_stopped_past_a_hairpin_vertex_moves_on_once_it_points_along_the_leg() -> None:
    # Past the vertex of a U-turn the closest point stays on the vertex; once the boat
    # points along the return leg the speed reference is no longer the corner's creep.
    path = _hairpin()
    controller = _controller()
    controller.compute(PlanarState(1.3, 0.005, math.pi, u_mps=0.0), path, 0.0)
    assert controller.debug[3] == pytest.approx(path.length_m - 1.205, abs=0.01)
    assert controller.debug[4] > 5 * controller.gains.corner_speed_mps


def test_hold_and_drift_gains_are_set_by_prefixed_name() -> None:
    from control.errors import ControlError

    controller = make_docking_controller(
        "dock", BOAT, 0.05, {"zeta": 1.2, "hold.max_offset_rad": 0.05,
                             "drift.current_gain_1ps": 0.3})
    assert isinstance(controller, DockController)
    assert controller.gains.zeta == 1.2
    assert controller.hold is not None and controller.hold.max_offset_rad == 0.05
    assert controller.observer.gains.current_gain_1ps == 0.3
    with pytest.raises(ControlError, match=r"hold\.max_ofset_rad"):
        make_docking_controller("dock", BOAT, 0.05, {"hold.max_ofset_rad": 0.05})


def test_a_go_around_backs_out_onto_the_axis_against_a_cross_current() -> None:
    # 7 cm off the axis 0.25 m from the dock point: too far off to go in, so it backs out
    # to 1 m and comes in again. A 2 cm/s current pushes it further off (-y), and the
    # drift observer knows it (as after an approach). Backing out along the axis with
    # only a small heading correction, the boat was set 16 cm off by the time it turned
    # (dev seed 7's first start went around until the time limit, never inside 5 cm).
    from control.dynamics import base_to_cg, cg_to_base, step

    current = (0.0, -0.02)
    controller = _controller()
    controller.observer.current_xy_mps = current
    state = base_to_cg(np.array([0.25, -0.07, math.pi, 0.08, 0.0, 0.0]), BOAT)
    backing = []
    for k in range(round(20.0 / 0.05)):
        base = cg_to_base(state, BOAT)
        force, torque = controller.compute(PlanarState.from_array(base), APPROACH, k * 0.05)
        backing.append((controller.debug[4] < 0, float(base[0]), float(base[1])))
        for _ in range(10):
            state = step(state, np.array([force, 0.0, torque]), BOAT, 0.005, current)
    assert backing[0][0], "the offset start must call a go-around"
    end = next(i for i, (b, _, _) in enumerate(backing) if not b)
    _, x_m, y_m = backing[end]
    assert x_m > 0.95  # backed out to go_around_until_m
    assert abs(y_m) < 0.03  # back on the axis, not set further off
    assert all(not b for b, _, _ in backing[end:])  # and in without a second go-around
