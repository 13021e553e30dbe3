"""RV-3SB kinematics: the DH table, A/B/C angles, warm-started inverse kinematics, reach."""

import math

import numpy as np
from dmpd.robot.kinematics import HOME_JOINTS, RV3SB, abc_of, forward, inverse, rotation_abc, wrist_reach
from hypothesis import given, settings
from hypothesis import strategies as st


def test_home_pose() -> None:
    pose = forward(RV3SB, HOME_JOINTS)
    np.testing.assert_allclose(pose[:3], [365.0, 0.0, 645.0], atol=1e-9)
    rot = rotation_abc(*pose[3:])
    np.testing.assert_allclose(rot[:, 2], [0, 0, -1], atol=1e-12)  # flange points down


def test_j1_turns_the_arm_about_the_base_axis() -> None:
    q = HOME_JOINTS.copy()
    q[0] = math.radians(90)
    np.testing.assert_allclose(forward(RV3SB, q)[:3], [0.0, 365.0, 645.0], atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-math.pi, math.pi),
    st.floats(-1.5, 1.5),
    st.floats(-math.pi, math.pi),
)
def test_abc_round_trip(a: float, b: float, c: float) -> None:
    rot = rotation_abc(a, b, c)
    np.testing.assert_allclose(rotation_abc(*abc_of(rot)), rot, atol=1e-12)


joint_values = st.tuples(
    st.floats(-2.5, 2.5),
    st.floats(-0.8, 1.8),
    st.floats(0.5, 2.6),
    st.floats(-2.0, 2.0),
    st.floats(0.4, 1.9),
    st.floats(-3.0, 3.0),
)


@settings(max_examples=40, deadline=None)
@given(joint_values, st.floats(-0.03, 0.03))
def test_inverse_from_a_nearby_start_recovers_the_pose(q: tuple, perturbation: float) -> None:
    q = np.array(q)
    pose = forward(RV3SB, q)
    result = inverse(RV3SB, pose, q + perturbation)
    assert result.converged
    np.testing.assert_allclose(forward(RV3SB, result.q)[:3], pose[:3], atol=1e-3)
    np.testing.assert_allclose(result.q, q, atol=1e-3)  # warm start keeps the same configuration


def test_unreachable_pose_does_not_converge_and_is_outside_reach() -> None:
    pose = forward(RV3SB, HOME_JOINTS)
    far = pose.copy()
    far[0] = 1200.0
    assert not inverse(RV3SB, far, HOME_JOINTS).converged
    distance, least, greatest = wrist_reach(RV3SB, far)
    assert distance > greatest
    distance, least, greatest = wrist_reach(RV3SB, pose)
    assert least < distance < greatest
