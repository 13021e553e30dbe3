"""Reproduction accuracy: a noisy, irregular 15 Hz rest-to-rest demo is reproduced within 0.3 mm RMSE of
its cleaned trajectory, and the fit report says so."""

import numpy as np
import pytest

from dmpd.learn import clean, learn, reproduce
from dmpd.testing.synthetic import SHAPES, synthetic_demonstration


@pytest.mark.parametrize("shape", SHAPES)
def test_reproduction_rmse_below_0_3_mm(shape):
    demo, _ = synthetic_demonstration(shape, seed=11)
    m = learn(demo, shape)
    c = clean(demo)
    roll = reproduce(m, duration=c.duration)
    rep = np.stack([np.interp(c.t, roll.t, roll.x[:, d]) for d in range(3)], axis=1)
    rmse = float(np.sqrt(np.mean(np.sum((rep - c.x) ** 2, axis=1))))
    assert rmse < 3e-4
    assert m.fit["rmse"] == pytest.approx(rmse, rel=1e-6)
    assert m.fit["max_error"] >= m.fit["rmse"]
    assert m.fit["n_bases"] == m.n_bases
    assert m.fit["tolerance_met"] is True


def test_reproduction_stays_close_to_the_true_path():
    demo, truth = synthetic_demonstration("parabola", noise=0.001, seed=12)
    m = learn(demo, "p")
    c = clean(demo)
    roll = reproduce(m, duration=c.duration)
    true = truth(roll.t + c.t_start)
    # 1 mm camera noise, 15 Hz: the learned motion follows the true movement to about a millimetre
    assert np.sqrt(np.mean(np.sum((roll.x - true) ** 2, axis=1))) < 2e-3


def test_motion_record_describes_the_demo():
    demo, truth = synthetic_demonstration("line", seed=13)
    m = learn(demo, "line", source="unit test")
    assert m.name == "line" and m.source == "unit test"
    assert np.linalg.norm(m.x0 - truth(0.0)) < 3e-3
    assert np.linalg.norm(m.g - truth(10.0)) < 3e-3
    assert 3.2 < m.tau < 4.4
    assert np.allclose(m.D, 2 * np.sqrt(m.K))
    assert np.exp(-m.alpha) == pytest.approx(0.01)
