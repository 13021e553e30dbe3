"""Bad demonstrations and learning options raise a ValueError that names the problem."""

import numpy as np
import pytest

from dmpd.learn import MIN_SAMPLES, Demonstration, learn
from dmpd.testing.synthetic import synthetic_demonstration

GOOD, _ = synthetic_demonstration("parabola", seed=80)


def test_too_few_samples():
    with pytest.raises(ValueError, match=f"at least {MIN_SAMPLES}"):
        Demonstration(GOOD.t[:5], GOOD.x[:5])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_or_inf_in_points(bad):
    x = GOOD.x.copy()
    x[10, 1] = bad
    with pytest.raises(ValueError, match=r"NaN or inf.*sample 10"):
        Demonstration(GOOD.t, x)


def test_nan_in_timestamps():
    t = GOOD.t.copy()
    t[3] = np.nan
    with pytest.raises(ValueError, match=r"demonstration\.t.*NaN"):
        Demonstration(t, GOOD.x)


@pytest.mark.parametrize("kind", ["repeat", "backwards"])
def test_timestamps_not_increasing(kind):
    t = GOOD.t.copy()
    t[12] = t[11] if kind == "repeat" else t[11] - 0.01
    with pytest.raises(ValueError, match=r"strictly increasing \(t\[12\]"):
        Demonstration(t, GOOD.x)


def test_demo_that_does_not_move():
    rng = np.random.default_rng(0)
    t = np.arange(60) / 15.0
    x = np.array([0.4, 0.0, 0.3]) + rng.normal(0, 0.0005, (60, 3))
    with pytest.raises(ValueError, match="does not move"):
        learn(Demonstration(t, x), "still")


@pytest.mark.parametrize(
    ("t", "x", "match"),
    [
        (np.zeros((10, 2)), np.zeros((10, 3)), r"demonstration\.t: expected shape \(N,\)"),
        (np.arange(10.0), np.zeros((9, 3)), r"demonstration\.x: expected shape \(10, n_dims\)"),
        (np.arange(10.0), np.zeros(10), r"demonstration\.x"),
        (np.arange(10.0), [["a"] * 3] * 10, "numeric"),
    ],
)
def test_wrong_shapes(t, x, match):
    with pytest.raises(ValueError, match=match):
        Demonstration(t, x)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"K": 0.0}, "K"),
        ({"K": [150.0, 150.0]}, "K"),
        ({"D": -1.0}, "D"),
        ({"n_bases": 0}, "n_bases"),
        ({"s_end": 0.0}, "s_end"),
        ({"tolerance": -1.0}, "tolerance"),
        ({"spacing": "log"}, "spacing"),
        ({"ridge": float("nan")}, "ridge"),
        ({"ridge": -1.0}, "ridge"),
        ({"grid_step": 0.0}, "grid_step"),
        ({"min_travel": float("nan")}, "min_travel"),
        ({"outlier_sigmas": "6"}, "outlier_sigmas"),
    ],
)
def test_bad_learning_options(options, match):
    with pytest.raises(ValueError, match=match):
        learn(GOOD, "p", **options)


def test_bad_demo_list():
    with pytest.raises(ValueError, match="at least one"):
        learn([], "p")
    with pytest.raises(ValueError, match=r"demos\[1\]"):
        learn([GOOD, "not a demo"], "p")
    two_d = Demonstration(GOOD.t, GOOD.x[:, :2])
    with pytest.raises(ValueError, match="same number of dimensions"):
        learn([GOOD, two_d], "p")


def test_motion_buried_in_noise():
    rng = np.random.default_rng(1)
    t = np.arange(60) / 15.0
    x = (
        np.array([0.4, 0.0, 0.3])
        + np.outer(np.clip(t - 1.0, 0, 1), [0.006, 0, 0])
        + rng.normal(0, 0.004, (60, 3))
    )
    with pytest.raises(ValueError, match="does not move"):
        learn(Demonstration(t, x), "noise")


def test_gain_of_wrong_type():
    with pytest.raises(ValueError, match="K"):
        learn(GOOD, "p", K="stiff")
