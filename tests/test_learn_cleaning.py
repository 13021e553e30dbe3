"""Cleaning a demonstration: outliers rejected, rest trimmed at both ends, spline on the real timestamps."""

import numpy as np

from dmpd.learn import Demonstration, clean
from dmpd.testing.synthetic import synthetic_demonstration


def test_outliers_are_rejected():
    demo, truth = synthetic_demonstration("s_curve", outliers=4, seed=21)
    far = np.linalg.norm(demo.x - truth(demo.t), axis=1) > 0.04
    assert far.sum() == 4
    c = clean(demo)
    assert not np.any(c.kept[far])
    assert c.kept.sum() >= demo.t.size - 8  # few good points lost
    err = np.linalg.norm(c.x - truth(c.t + c.t_start), axis=1)
    assert err.max() < 4e-3


def test_rest_is_trimmed_at_both_ends():
    demo, _ = synthetic_demonstration("parabola", rest=(1.5, 2.0), duration=3.0, seed=22)
    c = clean(demo)
    # the movement lies in [1.5, 4.5] s on the demo's clock; minimum-jerk tails are slow, so a little
    # of them may go, but none of the rest stays
    assert 1.2 < c.t_start < 1.75
    assert 2.6 < c.duration < 3.4
    assert c.t[0] == 0.0
    speed = np.linalg.norm(c.xd, axis=1)
    assert speed[0] < 0.05 * speed.max() and speed[-1] < 0.05 * speed.max()


def test_no_rest_means_nothing_trimmed():
    demo, _ = synthetic_demonstration("line", rest=(0.0, 0.0), seed=23)
    c = clean(demo)
    assert c.t_start - demo.t[0] < 0.25
    assert c.duration > demo.t[-1] - demo.t[0] - 0.5


def test_derivatives_come_from_the_spline_not_from_noise():
    demo, truth = synthetic_demonstration("line", noise=0.001, seed=24)
    c = clean(demo)
    h = 1e-4
    tt = c.t + c.t_start
    true_v = (truth(tt + h) - truth(tt - h)) / (2 * h)
    # central differences of raw 1 mm noise at 15 Hz give ~20 mm/s of noise; the spline is far better
    assert np.sqrt(np.mean(np.sum((c.xd - true_v) ** 2, axis=1))) < 0.01


def test_gaps_and_irregular_timestamps_are_handled():
    rng = np.random.default_rng(25)
    demo, truth = synthetic_demonstration("loop", seed=25, gaps=4, jitter=0.45)
    keep = np.ones(demo.t.size, dtype=bool)
    keep[20:32] = False  # a 0.8 s hole in the middle of the movement
    holed = Demonstration(demo.t[keep], demo.x[keep])
    c = clean(holed)
    err = np.linalg.norm(c.x - truth(c.t + c.t_start), axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.01
    assert rng is not None
