"""An axis whose start equals its end (x0 == g) learns a forcing term of its own; moving the goal on that
axis must neither diverge nor amplify: the forcing term is in metres, never divided or scaled by g - x0."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpd.dmp import Integrator
from dmpd.learn import Demonstration, learn
from dmpd.testing.synthetic import minimum_jerk


def _demo_with_flat_axis() -> Demonstration:
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(0.055, 0.08, 75))
    p = minimum_jerk((t - 0.6) / 3.5)
    # z goes up and comes back to exactly where it started: x0 == g on z
    x = np.stack([0.4 + 0.3 * p, 0.1 + 0.05 * p, 0.3 + 0.15 * np.sin(np.pi * p)], axis=1)
    return Demonstration(t, x + rng.normal(0, 0.0005, x.shape))


MOTION = learn(_demo_with_flat_axis(), "arch")


@settings(max_examples=12, deadline=None)
@given(dz=st.floats(-0.2, 0.2), at=st.floats(0.0, 0.7))
def test_goal_moved_on_the_flat_axis_converges_and_stays_bounded(dz, at):
    m = MOTION
    assert abs(m.g[2] - m.x0[2]) < 0.003
    integ = Integrator(m)
    new_goal = m.g + np.array([0.0, 0.0, dz])
    change = int(at * m.tau / integ.dt)
    peak = 0.0
    for k in range(int(3 * m.tau / integ.dt)):
        if k == change:
            integ.set_goal(new_goal)
        integ.step()
        peak = max(peak, abs(integ.x[2] - m.x0[2]))
    assert np.linalg.norm(integ.x - new_goal) < 1e-4
    # the arch keeps its height (about 0.15 m) plus at most the goal offset: no blow-up
    assert peak < 0.15 + abs(dz) + 0.03


def test_shape_of_the_flat_axis_is_reproduced():
    from dmpd.learn import reproduce

    roll = reproduce(MOTION)
    assert roll.x[:, 2].max() - MOTION.x0[2] > 0.13
