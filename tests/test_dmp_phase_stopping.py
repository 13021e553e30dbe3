"""Phase stopping: tau ds/dt = -alpha s / (1 + a_e |e|^2); the DMP waits while the follower lags."""

import math

import numpy as np
from motion_helpers import make_motion

from dmpd.dmp import Integrator, alpha_for_final_phase, phase_rate_factor
from dmpd.motion import Motion

ALPHA = alpha_for_final_phase(0.01)


def _motion() -> Motion:
    return make_motion(
        np.random.default_rng(3).normal(0, 0.05, (3, 12)), [0.0, 0.0, 0.0], [0.3, 0.1, 0.2], 3.0
    )


def test_phase_follows_exact_exponential_without_error():
    integ = Integrator(_motion())
    for _ in range(200):
        integ.step()
    assert math.isclose(integ.s, math.exp(-ALPHA * integ.t / 3.0), rel_tol=1e-9)


def test_large_tracking_error_nearly_stops_the_phase():
    integ = Integrator(_motion(), a_e=1e4)
    for _ in range(50):
        integ.step()
    s_before, x_before = integ.s, integ.x.copy()
    for _ in range(200):
        integ.step(tracking_error=0.1)  # factor 1 / (1 + 1e4 * 0.01) = 1 / 101
    expected = s_before * math.exp(-ALPHA * 200 * integ.dt / (3.0 * 101.0))
    assert math.isclose(integ.s, expected, rel_tol=1e-9)
    free = Integrator(_motion())
    for _ in range(250):
        free.step()
    assert integ.s > free.s * 1.5
    # position keeps moving only as the spring system settles towards the held phase, far less than free
    assert np.linalg.norm(integ.x - x_before) < np.linalg.norm(free.x - x_before)


def test_phase_resumes_after_the_error_is_gone_and_motion_finishes():
    integ = Integrator(_motion())
    for k in range(int(5 * 3.0 / integ.dt)):
        integ.step(tracking_error=0.05 if 100 <= k < 300 else 0.0)
    assert integ.finished


def test_rate_factor():
    assert phase_rate_factor(0.0, 1e4) == 1.0
    assert math.isclose(phase_rate_factor(0.01, 1e4), 0.5)
