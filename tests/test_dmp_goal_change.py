"""A goal change at any cycle goes through the goal filter: no jump, and convergence to the new goal."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpd.dmp import Integrator, alpha_for_final_phase, make_basis
from dmpd.motion import Motion

ALPHA = alpha_for_final_phase(0.01)


def _motion() -> Motion:
    rng = np.random.default_rng(4)
    return Motion(
        "m",
        rng.normal(0, 0.05, (3, 20)),
        [150.0] * 3,
        [2 * np.sqrt(150.0)] * 3,
        ALPHA,
        make_basis(20, ALPHA),
        [0.3, -0.1, 0.2],
        [0.55, 0.1, 0.3],
        3.0,
    )


@settings(max_examples=20, deadline=None)
@given(
    at=st.floats(0.05, 0.9),
    offset=st.lists(st.floats(-0.1, 0.1), min_size=3, max_size=3),
)
def test_goal_change_converges_to_the_new_goal_without_jumps(at, offset):
    m = _motion()
    integ = Integrator(m)
    new_goal = m.g + np.array(offset)
    steps = int(3.0 * m.tau / integ.dt)
    change = int(at * m.tau / integ.dt)
    xs, xds = [], []
    for k in range(steps):
        if k == change:
            integ.set_goal(new_goal)
            assert np.allclose(integ.goal, m.g)  # the filtered goal starts where it was
            assert np.allclose(integ.goal_target, new_goal)
        integ.step()
        xs.append(integ.x.copy())
        xds.append(integ.xd.copy())
    assert np.linalg.norm(integ.x - new_goal) < 1e-4
    assert np.linalg.norm(integ.goal - new_goal) < 1e-6
    # continuity: the velocity change per cycle stays bounded as in an undisturbed run (no step in x or v)
    dv = np.linalg.norm(np.diff(np.array(xds), axis=0), axis=1)
    assert dv.max() < 0.02
    dx = np.linalg.norm(np.diff(np.array(xs), axis=0), axis=1)
    assert dx.max() < 0.01


def test_goal_jump_does_not_make_the_acceleration_jump():
    """The velocity checks above would also pass with an unfiltered goal (a 0.1 m step changes v by only
    ~0.016 m/s in one cycle); the acceleration is what a goal step makes jump (2.5 m/s^2 here, unfiltered)."""
    m = _motion()
    integ = Integrator(m)
    change = int(0.5 * m.tau / integ.dt)
    xdds = []
    for k in range(2 * change):
        if k == change:
            integ.set_goal(m.g + np.array([0.1, 0.1, 0.1]))
        integ.step()
        xdds.append(integ.xdd.copy())
    da = np.linalg.norm(np.diff(np.array(xdds), axis=0), axis=1)
    undisturbed = np.delete(da, [change - 1, change]).max()
    assert da[change - 1 : change + 1].max() <= max(undisturbed, 0.15)


def test_without_goal_change_the_run_is_unchanged_by_setting_the_same_goal():
    m = _motion()
    a, b = Integrator(m), Integrator(m)
    for k in range(300):
        if k == 100:
            b.set_goal(m.g)
        a.step()
        b.step()
    assert np.allclose(a.x, b.x, atol=1e-12)


def test_goal_given_at_start_is_not_filtered():
    m = _motion()
    integ = Integrator(m)
    integ.start(goal=[0.6, 0.2, 0.3])
    assert np.allclose(integ.goal, [0.6, 0.2, 0.3])
    for _ in range(int(2.5 * m.tau / integ.dt)):
        integ.step()
    assert np.linalg.norm(integ.x - [0.6, 0.2, 0.3]) < 1e-4


def test_goal_put_does_not_make_the_jerk_jump():
    """The goal filter is second order: at a put g and dg/dt are continuous, so the DMP's jerk (K dg/dt /
    tau^2 + ...) does not step either. With a first-order filter dg/dt jumped to (g_target - g) alpha_g / tau
    at once: here a jerk step of 10 m/s^3 in one cycle (undisturbed: 0.03), which temporal coupling could not
    take away and the limiter had to."""
    m = _motion()
    integ = Integrator(m)
    change = int(0.5 * m.tau / integ.dt)
    xdds = []
    for k in range(2 * change):
        if k == change:
            integ.set_goal(m.g + np.array([0.1, 0.1, 0.1]))
        integ.step()
        xdds.append(integ.xdd.copy())
    jerk = np.diff(np.array(xdds), axis=0) / integ.dt
    step = np.linalg.norm(np.diff(jerk, axis=0), axis=1)  # jerk change per cycle, m/s^3
    assert step[change - 3 : change + 3].max() <= 0.5
    assert np.linalg.norm(jerk[change : change + 70], axis=1).max() <= 3.0  # 10.3 with the first-order one
