"""Spatial invariance: a translated demonstration gives the translated motion (same weights)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpd.learn import Demonstration, learn, reproduce
from dmpd.testing.synthetic import synthetic_demonstration

DEMO, _ = synthetic_demonstration("s_curve", seed=60)
MOTION = learn(DEMO, "s", n_bases=15)


@pytest.mark.slow
@settings(max_examples=8, deadline=None)
@given(shift=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3))
def test_translated_demo_gives_translated_motion(shift):
    shift = np.array(shift)
    moved = learn(Demonstration(DEMO.t, DEMO.x + shift), "s", n_bases=15)
    assert np.allclose(moved.x0, MOTION.x0 + shift, atol=1e-7)
    assert np.allclose(moved.g, MOTION.g + shift, atol=1e-7)
    assert np.allclose(moved.weights, MOTION.weights, atol=1e-5 * np.abs(MOTION.weights).max())
    a, b = reproduce(MOTION), reproduce(moved)
    assert np.max(np.abs(b.x - shift - a.x)) < 1e-6


@settings(max_examples=8, deadline=None)
@given(shift=st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3))
def test_replaying_from_a_translated_start_and_goal_translates_the_path(shift):
    shift = np.array(shift)
    a = reproduce(MOTION)
    b = reproduce(MOTION, x0=MOTION.x0 + shift, goal=MOTION.g + shift)
    assert np.max(np.abs(b.x - shift - a.x)) < 1e-9
