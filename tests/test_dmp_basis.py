"""Basis placement: centres equally spaced in time (default) or in phase; widths for even overlap."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpd.dmp import Basis, activations, alpha_for_final_phase, make_basis, phase_time

ALPHA = alpha_for_final_phase(0.01)


@given(n=st.integers(2, 60))
@settings(max_examples=20, deadline=None)
def test_time_spaced_centres_are_equally_spaced_in_time(n):
    b = make_basis(n, ALPHA, "time")
    times = phase_time(b.centres, 1.0, ALPHA)
    assert np.allclose(np.diff(times), 1.0 / (n - 1))
    assert times[0] == pytest.approx(0.0) and times[-1] == pytest.approx(1.0)


@given(n=st.integers(10, 60))
@settings(max_examples=20, deadline=None)
def test_time_spaced_gaussians_are_at_half_height_at_the_neighbours_centres(n):
    b = make_basis(n, ALPHA, "time")
    i = n // 2
    # midway in time between two centres both Gaussians are about equal; at a neighbour's centre ~0.5
    mid_t = (i + 0.5) / (n - 1)
    psi = activations(math.exp(-ALPHA * mid_t), b)
    assert psi[i] == pytest.approx(psi[i + 1], rel=0.25)
    assert activations(b.centres[i + 1], b)[i] == pytest.approx(0.5, abs=0.2)
    assert activations(b.centres[i - 1], b)[i] == pytest.approx(0.5, abs=0.2)


def test_phase_spaced_centres_are_equally_spaced_in_phase():
    b = make_basis(9, ALPHA, "phase")
    assert np.allclose(np.diff(b.centres), (math.exp(-ALPHA) - 1.0) / 8)
    assert np.all(b.widths == b.widths[0])


def test_time_spacing_covers_the_end_of_the_motion_better_than_phase_spacing():
    # thesis 7.2.3: phase-spaced centres crowd the start (in time); the last third is nearly uncovered
    t = np.linspace(0.66, 1.0, 50)
    s = np.exp(-ALPHA * t)
    time_cover = activations(s, make_basis(9, ALPHA, "time")).max(axis=1).min()
    assert time_cover > 0.8  # some Gaussian is near its peak at every instant of the last third
    count_time = np.sum(phase_time(make_basis(9, ALPHA, "time").centres, 1.0, ALPHA) > 0.66)
    count_phase = np.sum(phase_time(make_basis(9, ALPHA, "phase").centres, 1.0, ALPHA) > 0.66)
    assert count_time == 3 and count_phase == 1


def test_width_argument_is_the_normalised_time_width():
    b = make_basis(5, ALPHA, "time", width=100.0)
    assert np.allclose(b.widths * (ALPHA * b.centres) ** 2, 100.0)


@pytest.mark.parametrize("bad", [0, -3, 2.5, True])
def test_bad_count(bad):
    with pytest.raises(ValueError, match="n_bases"):
        make_basis(bad, ALPHA)


def test_bad_spacing_and_width():
    with pytest.raises(ValueError, match="spacing"):
        make_basis(5, ALPHA, "log")
    with pytest.raises(ValueError, match="width"):
        make_basis(5, ALPHA, width=-1.0)
    for alpha in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="alpha"):
            make_basis(5, alpha)
    with pytest.raises(ValueError, match="s_end"):
        alpha_for_final_phase(1.5)
    with pytest.raises(ValueError, match="widths"):
        Basis(np.array([1.0, 0.5]), np.array([1.0]))
    with pytest.raises(ValueError, match="centres"):
        Basis(np.array([1.5]), np.array([1.0]))
