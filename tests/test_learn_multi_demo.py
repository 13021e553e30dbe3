"""Several demonstrations of one motion are learned together (rows stacked, each with its tau, x0, g)."""

import numpy as np

from dmpd.learn import clean, learn, reproduce
from dmpd.testing.synthetic import synthetic_demonstration


def test_stacked_demos_average_out_the_noise():
    demos = [synthetic_demonstration("parabola", noise=0.0015, seed=40 + k)[0] for k in range(5)]
    _, truth = synthetic_demonstration("parabola", seed=40)
    one = learn(demos[0], "p", n_bases=15)
    many = learn(demos, "p", n_bases=15)
    assert many.fit["n_demos"] == 5 and one.fit["n_demos"] == 1

    def error(m):
        c = clean(demos[0])
        roll = reproduce(m, duration=c.duration)
        return np.sqrt(np.mean(np.sum((roll.x - truth(roll.t + c.t_start)) ** 2, axis=1)))

    assert error(many) < error(one)


def test_demos_of_different_duration_and_place_share_one_shape():
    a, _ = synthetic_demonstration("s_curve", duration=3.0, seed=50)
    b, _ = synthetic_demonstration("s_curve", duration=4.5, start=(0.2, 0.1, 0.4), seed=51)
    both = learn([a, b], "s", n_bases=20)
    # replaying towards b's own start and goal with b's duration reproduces b
    cb = clean(b)
    roll = reproduce(both, x0=cb.x[0], goal=cb.x[-1], tau=cb.duration, duration=cb.duration)
    rep = np.stack([np.interp(cb.t, roll.t, roll.x[:, d]) for d in range(3)], axis=1)
    # the demos' trimmed starts differ by a few hundredths of normalised time: a few mm at most
    assert np.sqrt(np.mean(np.sum((rep - cb.x) ** 2, axis=1))) < 3e-3
    assert np.allclose(both.x0, clean(a).x[0])  # the record's x0, g, tau are the first demo's
