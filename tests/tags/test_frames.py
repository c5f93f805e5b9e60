"""The frames module: conversions applied and inverted, and the conventions they encode."""

from __future__ import annotations

import math

import gtsam
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from tags.frames import (
    R_BASE_OPTICAL,
    enu_to_ned,
    flu_to_frd,
    heading_of,
    ned_body_to_flu,
    pose2d_to_pose3,
    pose3_from_tq,
    pose3_to_pose2d,
    pose3_to_tq,
    quat_xyzw_from_rot,
    rot_from_quat_xyzw,
    tag_corners_in_tag_frame,
    thesis_J,
    wrap_angle,
)

angles = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False)
vectors = st.lists(st.floats(min_value=-1e3, max_value=1e3, allow_nan=False), min_size=3,
                   max_size=3)


@given(angles)
def test_wrapped_angles_land_in_half_open_interval_and_keep_their_direction(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi <= w < math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


def test_wrap_angle_works_elementwise_on_arrays() -> None:
    out = wrap_angle(np.array([math.pi, -math.pi, 3 * math.pi / 2]))
    np.testing.assert_allclose(out, [-math.pi, -math.pi, -math.pi / 2])


@given(vectors)
def test_enu_ned_and_flu_frd_conversions_are_their_own_inverse(v: list[float]) -> None:
    np.testing.assert_allclose(enu_to_ned(enu_to_ned(np.array(v))), v)
    np.testing.assert_allclose(flu_to_frd(flu_to_frd(np.array(v))), v)


def test_enu_north_is_ned_x_and_up_is_minus_down() -> None:
    np.testing.assert_allclose(enu_to_ned([0.0, 1.0, 0.0]), [1.0, 0.0, 0.0])
    np.testing.assert_allclose(enu_to_ned([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0])


@given(st.floats(-4, 4), st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3))
def test_thesis_jacobian_equals_planar_rotation_after_ned_to_flu(
    theta: float, u: float, v: float, r: float
) -> None:
    thesis = thesis_J(theta) @ np.array([u, v, r])
    u_f, v_f, r_f = ned_body_to_flu(np.array([u, v, r]))
    c, s = math.cos(theta), math.sin(theta)
    ours = np.array([c * u_f - s * v_f, s * u_f + c * v_f, r_f])
    np.testing.assert_allclose(thesis, ours, atol=1e-12)


def test_a_boat_turning_to_starboard_in_the_thesis_frame_turns_clockwise_in_map() -> None:
    # Positive r in cg_ned (z down) is a right turn: heading must decrease in map.
    assert thesis_J(0.3)[2] @ np.array([0.0, 0.0, 1.0]) < 0


@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3.1, 3.1))
def test_planar_pose_round_trips_through_pose3(x: float, y: float, h: float) -> None:
    x2, y2, h2 = pose3_to_pose2d(pose2d_to_pose3(x, y, h))
    assert math.isclose(x, x2, abs_tol=1e-9) and math.isclose(y, y2, abs_tol=1e-9)
    assert math.isclose(wrap_angle(h - h2), 0.0, abs_tol=1e-9)


def test_heading_ignores_roll_and_pitch() -> None:
    pose = pose2d_to_pose3(0.0, 0.0, 1.0, roll_rad=0.05, pitch_rad=-0.05)
    assert math.isclose(heading_of(pose), 1.0, abs_tol=5e-3)


def test_docked_pose_points_into_the_dock() -> None:
    docked = pose2d_to_pose3(0.0, 0.0, math.pi)
    forward_map = docked.rotation().matrix() @ np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(forward_map, [-1.0, 0.0, 0.0], atol=1e-12)


def test_quaternion_round_trip_and_pose_round_trip() -> None:
    R = gtsam.Rot3.Ypr(0.4, -0.2, 0.1).matrix()
    np.testing.assert_allclose(rot_from_quat_xyzw(quat_xyzw_from_rot(R)), R, atol=1e-12)
    pose = pose3_from_tq([1.0, 2.0, 3.0], quat_xyzw_from_rot(R))
    t, q = pose3_to_tq(pose)
    np.testing.assert_allclose(t, [1.0, 2.0, 3.0])
    assert q[3] >= 0


def test_forward_camera_optical_axis_is_base_x_and_image_down_is_base_minus_z() -> None:
    np.testing.assert_allclose(R_BASE_OPTICAL @ [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(R_BASE_OPTICAL @ [0.0, 1.0, 0.0], [0.0, 0.0, -1.0])
    np.testing.assert_allclose(R_BASE_OPTICAL @ [1.0, 0.0, 0.0], [0.0, -1.0, 0.0])
    assert math.isclose(np.linalg.det(R_BASE_OPTICAL), 1.0)


def test_tag_corners_run_clockwise_from_top_left_as_seen_facing_the_tag() -> None:
    c = tag_corners_in_tag_frame(0.2)
    np.testing.assert_allclose(c[0], [-0.1, 0.1, 0.0])
    np.testing.assert_allclose(c[2], [0.1, -0.1, 0.0])
    # Seen from +z (the viewer), TL -> TR -> BR is clockwise: negative z of the cross product.
    assert np.cross(c[1] - c[0], c[2] - c[1])[2] < 0
