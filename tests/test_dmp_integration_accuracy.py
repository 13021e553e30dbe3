"""The per-cycle integration is exact up to the input's curvature: 7.1 ms vs a 0.1 ms reference and vs an
adaptive solver of the textbook (x, v) equations."""

import numpy as np
from dmpd.dmp import alpha_for_final_phase, forcing, make_basis
from dmpd.learn import reproduce
from dmpd.motion import Motion
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

ALPHA = alpha_for_final_phase(0.01)


def _motion(
    seed: int, n_bases: int = 25, K: float = 150.0, D: float | None = None, tau: float = 3.5
) -> Motion:
    rng = np.random.default_rng(seed)
    D = 2 * np.sqrt(K) if D is None else D
    return Motion(
        "random",
        rng.normal(0, 0.05, (3, n_bases)),
        [K] * 3,
        [D] * 3,
        ALPHA,
        make_basis(n_bases, ALPHA),
        rng.uniform(-0.3, 0.3, 3),
        rng.uniform(-0.3, 0.3, 3),
        tau,
    )


def _textbook(m: Motion, t_eval: np.ndarray) -> np.ndarray:
    """tau dv = K(g-x) - D v - K(g-x0)s + K f(s), tau dx = v, tau ds = -alpha s, by an adaptive RK."""

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        x, v, s = y[:3], y[3:6], y[6]
        f = forcing(s, m.weights, m.basis)
        dv = (m.K * (m.g - x) - m.D * v - m.K * (m.g - m.x0) * s + m.K * f) / m.tau
        return np.concatenate([v / m.tau, dv, [-m.alpha * s / m.tau]])

    y0 = np.concatenate([m.x0, np.zeros(3), [1.0]])
    sol = solve_ivp(rhs, (0.0, t_eval[-1]), y0, t_eval=t_eval, method="DOP853", rtol=1e-11, atol=1e-13)
    return sol.y[:3].T


def test_control_cycle_matches_fine_reference_within_50_um():
    m = _motion(0)
    coarse = reproduce(m, dt=0.0071, duration=1.2 * m.tau)
    fine = reproduce(m, dt=0.0001, duration=1.2 * m.tau)
    fine_at = np.stack([np.interp(coarse.t, fine.t, fine.x[:, d]) for d in range(3)], axis=1)
    assert np.max(np.linalg.norm(coarse.x - fine_at, axis=1)) < 5e-5


def test_matches_adaptive_solver_of_the_textbook_equations():
    m = _motion(1)
    roll = reproduce(m, dt=0.0071, duration=1.5 * m.tau)
    ref = _textbook(m, roll.t)
    assert np.max(np.linalg.norm(roll.x - ref, axis=1)) < 5e-5
    # velocity and acceleration are consistent with the positions
    assert np.allclose(np.gradient(roll.x, roll.t, axis=0)[5:-5], roll.xd[5:-5], atol=2e-3)


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    K=st.floats(50.0, 400.0),
    zeta=st.floats(0.5, 1.5),
    tau=st.floats(1.0, 6.0),
    n_bases=st.integers(5, 40),
)
def test_accuracy_holds_across_gains_durations_and_bases(seed, K, zeta, tau, n_bases):
    m = _motion(seed, n_bases=n_bases, K=K, D=2 * zeta * np.sqrt(K), tau=tau)
    roll = reproduce(m, dt=0.0071, duration=1.2 * tau)
    ref = _textbook(m, roll.t)
    assert np.max(np.linalg.norm(roll.x - ref, axis=1)) < 1e-4
