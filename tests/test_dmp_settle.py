"""After t > tau the motion settles at g and stays there: no drift."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from motion_helpers import make_motion

from dmpd.dmp import Integrator, alpha_for_final_phase, make_basis
from dmpd.motion import Motion

ALPHA = alpha_for_final_phase(0.01)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 1000), spacing=st.sampled_from(["time", "phase"]), scale=st.floats(0.01, 0.5))
def test_settles_at_goal_and_stays(seed, spacing, scale):
    rng = np.random.default_rng(seed)
    m = Motion(
        "m",
        rng.normal(0, scale, (3, 20)),
        [150.0] * 3,
        [24.5] * 3,
        ALPHA,
        make_basis(20, ALPHA, spacing),
        rng.uniform(-0.3, 0.3, 3),
        rng.uniform(-0.3, 0.3, 3),
        2.0,
    )
    integ = Integrator(m)
    while integ.t < 3 * m.tau:
        integ.step()
    settled = integ.x.copy()
    assert np.linalg.norm(settled - m.g) < 5e-4
    assert integ.finished
    while integ.t < 20 * m.tau:
        integ.step()
    assert np.linalg.norm(integ.x - m.g) <= np.linalg.norm(settled - m.g) + 1e-12
    assert np.linalg.norm(integ.x - m.g) < 1e-9
    assert np.linalg.norm(integ.xd) < 1e-9


def test_not_finished_before_the_phase_has_run():
    m = make_motion(np.zeros((3, 5)), [0, 0, 0], [0.3, 0, 0], 2.0)
    integ = Integrator(m)
    while integ.t < 0.9 * m.tau:
        integ.step()
        assert not integ.finished
    assert 0.85 < integ.progress < 0.95


def test_extremely_narrow_bases_stay_finite():
    basis = make_basis(3, ALPHA, width=1e7)  # Gaussians far narrower than their spacing
    m = Motion("m", np.full((3, 3), 0.01), [150.0] * 3, [24.5] * 3, ALPHA, basis, [0, 0, 0], [0.3, 0, 0], 2.0)
    integ = Integrator(m)
    while integ.t < 3 * m.tau:
        integ.step()
        assert np.all(np.isfinite(integ.x))
    assert np.linalg.norm(integ.x - m.g) < 5e-4
