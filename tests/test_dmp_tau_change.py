"""tau scales the duration and keeps the shape; a tau change mid-run does not make the velocity jump."""

import numpy as np
from dmpd.dmp import Integrator, alpha_for_final_phase, make_basis
from dmpd.learn import reproduce
from dmpd.motion import Motion
from hypothesis import given, settings
from hypothesis import strategies as st

ALPHA = alpha_for_final_phase(0.01)


def _motion() -> Motion:
    rng = np.random.default_rng(5)
    return Motion(
        "m",
        rng.normal(0, 0.05, (3, 20)),
        [150.0] * 3,
        [24.0] * 3,
        ALPHA,
        make_basis(20, ALPHA),
        [0.3, -0.1, 0.2],
        [0.55, 0.1, 0.3],
        3.0,
    )


@settings(max_examples=10, deadline=None)
@given(factor=st.floats(0.5, 2.0))
def test_tau_scales_duration_and_keeps_the_shape(factor):
    m = _motion()
    dt = 0.001
    base = reproduce(m, dt=dt, duration=1.2 * m.tau)
    scaled = reproduce(m, tau=factor * m.tau, dt=dt, duration=1.2 * factor * m.tau)
    # x_scaled(factor * t) == x_base(t)
    at = np.stack([np.interp(factor * base.t, scaled.t, scaled.x[:, d]) for d in range(3)], axis=1)
    assert np.max(np.linalg.norm(at - base.x, axis=1)) < 2e-4
    # velocities scale by 1 / factor
    vat = np.stack([np.interp(factor * base.t, scaled.t, scaled.xd[:, d]) for d in range(3)], axis=1)
    assert np.max(np.abs(vat * factor - base.xd)) < 2e-3


@settings(max_examples=10, deadline=None)
@given(at=st.floats(0.1, 0.8), factor=st.floats(0.5, 2.5))
def test_tau_change_mid_run_keeps_velocity_continuous(at, factor):
    m = _motion()
    integ = Integrator(m)
    change = int(at * m.tau / integ.dt)
    prev = None
    jumps = []
    for k in range(change + 3):
        if k == change:
            before = integ.xd.copy()
            integ.set_tau(factor * m.tau)
            assert np.array_equal(integ.xd, before)  # the state carries over untouched
        integ.step()
        if prev is not None:
            jumps.append(np.linalg.norm(integ.xd - prev))
        prev = integ.xd.copy()
    # the velocity change across the switching cycle is one cycle of acceleration, not a jump
    peak_acc = max(np.linalg.norm(integ.xdd), 1.0)
    assert jumps[-3] < 3 * peak_acc * integ.dt


def test_longer_tau_then_still_reaches_the_goal():
    m = _motion()
    integ = Integrator(m)
    for k in range(int(4 * m.tau / integ.dt)):
        if k == 150:
            integ.set_tau(1.5 * m.tau)
        integ.step()
    assert np.linalg.norm(integ.x - m.g) < 1e-4
    assert integ.finished
