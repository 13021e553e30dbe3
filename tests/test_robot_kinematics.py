"""RV-3SB kinematics: the DH table, A/B/C angles, warm-started inverse kinematics (closed form and damped
least squares), reach."""

import dataclasses
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpd.robot.kinematics import (
    CLOSED_FORM_J5,
    CLOSED_FORM_STEP,
    HOME_JOINTS,
    RV3SB,
    abc_of,
    closed_form_solutions,
    forward,
    frames,
    inverse,
    rotation_abc,
    wrist_reach,
)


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


def _iterated_arm():
    """The RV-3SB solved by damped least squares only (the closed form switched off)."""
    arm = dataclasses.replace(RV3SB)
    object.__setattr__(arm, "closed_form", False)
    return arm


def _wrapped(q: np.ndarray) -> np.ndarray:
    return (q + math.pi) % (2 * math.pi) - math.pi


@settings(max_examples=60, deadline=None)
@given(joint_values)
def test_the_scalar_forward_kinematics_is_the_dh_chain(q: tuple) -> None:
    q = np.array(q)
    t = frames(RV3SB, q)[6]
    np.testing.assert_allclose(forward(RV3SB, q)[:3], t[:3, 3], atol=1e-9)
    np.testing.assert_allclose(rotation_abc(*forward(RV3SB, q)[3:]), t[:3, :3], atol=1e-12)


@settings(max_examples=80, deadline=None)
@given(joint_values)
def test_every_closed_form_solution_meets_the_pose_and_one_is_the_joints_it_came_from(q: tuple) -> None:
    q = np.array(q)
    pose = forward(RV3SB, q)
    solutions = [np.array(s) for s in closed_form_solutions(RV3SB, pose)]
    assert 2 <= len(solutions) <= 8
    for s in solutions:
        reached = forward(RV3SB, s)
        np.testing.assert_allclose(reached[:3], pose[:3], atol=1e-6)
        np.testing.assert_allclose(rotation_abc(*reached[3:]), rotation_abc(*pose[3:]), atol=1e-9)
    assert min(float(np.abs(_wrapped(s - q)).max()) for s in solutions) < 1e-9


@settings(max_examples=60, deadline=None)
@given(joint_values, st.lists(st.floats(0.005, 0.05), min_size=6, max_size=6))
def test_the_closed_form_answers_as_the_iteration_does_on_the_same_configuration(
    q: tuple, nudge: list
) -> None:
    q = np.array(q)
    start = q + np.array(nudge)
    pose = forward(RV3SB, q)
    fast = inverse(RV3SB, pose, start)
    slow = inverse(_iterated_arm(), pose, start)
    assert fast.converged and slow.converged
    assert fast.iterations == 0 < slow.iterations  # the closed form answered, without iterating (a start
    # off the pose: the iteration needs at least one step)
    np.testing.assert_allclose(fast.q, slow.q, atol=1e-3)  # the iteration stops within its tolerances
    np.testing.assert_allclose(fast.q, q, atol=1e-9)
    assert fast.position_error < 1e-9 and fast.orientation_error < 1e-9


def test_near_the_wrist_singularity_and_on_a_flip_the_iteration_decides() -> None:
    q = HOME_JOINTS.copy()
    q[0], q[3] = 0.3, 0.4
    q[4] = 0.5 * CLOSED_FORM_J5  # J5 within the band: the iteration's own answer (it fails as a controller
    # does, which the simulator reports as the singularity's alarm)
    pose = forward(RV3SB, q)
    near = inverse(RV3SB, pose, q + 0.01)
    assert near.iterations > 0
    slow = inverse(_iterated_arm(), pose, q + 0.01)
    assert near.converged == slow.converged
    np.testing.assert_allclose(near.q, slow.q, atol=1e-12)
    q[4] = 1.0
    far_start = q.copy()
    far_start[0] += 2 * CLOSED_FORM_STEP  # a start on no nearby solution: not the closed form's to choose
    flip = inverse(RV3SB, forward(RV3SB, q), far_start)
    assert flip.iterations > 0
