"""The learning target (the corrected eq. 13 of docs/design.md) and the ridge fit."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpd.dmp import alpha_for_final_phase, design_matrix, fit_weights, forcing, forcing_target, make_basis
from dmpd.learn import reproduce
from dmpd.motion import Motion

ALPHA = alpha_for_final_phase(0.01)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 1000), n=st.integers(3, 40), spacing=st.sampled_from(["time", "phase"]))
def test_fit_recovers_weights_from_an_exact_forcing_term(seed, n, spacing):
    rng = np.random.default_rng(seed)
    basis = make_basis(n, ALPHA, spacing)
    w = rng.normal(0, 0.1, (3, n))
    s = np.exp(-ALPHA * np.linspace(0, 1, 500))
    f = forcing(s, w, basis)
    w_fit = fit_weights(design_matrix(s, basis), f, ridge=0.0)
    assert np.allclose(forcing(s, w_fit, basis), f, atol=1e-9)


def test_target_of_a_dmp_trajectory_is_its_own_forcing_term():
    rng = np.random.default_rng(2)
    basis = make_basis(12, ALPHA)
    m = Motion(
        "m",
        rng.normal(0, 0.05, (3, 12)),
        [150.0, 100.0, 200.0],
        [20.0, 15.0, 30.0],
        ALPHA,
        basis,
        [0.1, 0.2, 0.3],
        [0.4, 0.0, 0.5],
        2.0,
    )
    roll = reproduce(m, dt=0.0005)
    f = forcing_target(roll.x, roll.xd, roll.xdd, roll.s, m.tau, m.K, m.D, m.x0, m.g)
    assert np.allclose(f, forcing(roll.s, m.weights, basis), atol=1e-6)


def test_ridge_shrinks_only_when_asked():
    rng = np.random.default_rng(3)
    basis = make_basis(30, ALPHA)
    s = np.exp(-ALPHA * np.linspace(0, 1, 60))
    f = rng.normal(0, 0.01, (60, 3))
    A = design_matrix(s, basis)
    small = fit_weights(A, f, ridge=1e-10)
    big = fit_weights(A, f, ridge=10.0)
    assert np.linalg.norm(big) < 0.5 * np.linalg.norm(small)


def test_fit_is_fast_shape():
    basis = make_basis(50, ALPHA)
    s = np.exp(-ALPHA * np.linspace(0, 1, 500))
    A = design_matrix(s, basis)
    assert A.shape == (500, 50)
    assert np.allclose(A.sum(axis=1), s)  # normalised activations times s
