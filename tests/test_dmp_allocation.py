"""One control cycle allocates no arrays: the traced peak memory does not rise during a step."""

import tracemalloc

import numpy as np
from motion_helpers import make_motion

from dmpd.dmp import Integrator, alpha_for_final_phase

ALPHA = alpha_for_final_phase(0.01)
# a step may create a few Python floats (24 bytes each); one new (3,) array is 120 bytes
LIMIT = 100


def _integrator() -> Integrator:
    rng = np.random.default_rng(0)
    m = make_motion(rng.normal(0, 0.05, (3, 25)), [0.0, 0.0, 0.0], [0.3, 0.1, 0.2], 3.5, D=24.0)
    return Integrator(m)


def _transient_peak(fn, calls: int = 500, runs: int = 3) -> int:
    """The worst rise of the traced memory over ``calls`` calls, the least of ``runs`` such measures:
    tracemalloc traces every thread, and one left running by another test (a Zenoh session, a simulated
    controller) may allocate during one measure; an allocation of ``fn``'s own shows in every one."""
    fn()  # warm up
    measures = []
    for _ in range(runs):
        tracemalloc.start()
        try:
            worst = 0
            for _ in range(calls):
                base, _ = tracemalloc.get_traced_memory()
                tracemalloc.reset_peak()
                fn()
                _, peak = tracemalloc.get_traced_memory()
                worst = max(worst, peak - base)
        finally:
            tracemalloc.stop()
        measures.append(worst)
    return min(measures)


def test_the_measure_sees_one_small_array():
    assert _transient_peak(lambda: np.zeros(3)) > LIMIT


def test_step_allocates_no_array():
    integ = _integrator()
    assert _transient_peak(integ.step) < LIMIT


def test_step_with_tracking_error_and_goal_change_allocates_no_array():
    integ = _integrator()
    integ.set_goal([0.35, 0.05, 0.25])
    assert _transient_peak(lambda: integ.step(tracking_error=0.003)) < LIMIT


def test_steps_after_a_missed_cycle_allocate_no_array():
    """The generator steps 2 dt after a missed cycle, then dt again: each dt's discretisation is kept."""
    integ = _integrator()
    dt = integ.dt

    def late_then_on_time() -> None:
        integ.step(dt=2 * dt)
        integ.step(dt=dt)

    assert _transient_peak(late_then_on_time) < LIMIT


def test_outputs_are_updated_in_place():
    integ = _integrator()
    arrays = (integ.x, integ.xd, integ.xdd)
    before = integ.x.copy()
    for _ in range(10):
        integ.step()
    assert all(a is b for a, b in zip((integ.x, integ.xd, integ.xdd), arrays, strict=True))
    assert not np.array_equal(integ.x, before)


def test_step_with_obstacles_allocates_no_array():
    integ = _integrator()
    integ.set_obstacles([[0.15, 0.05, 0.1], [0.2, 0.0, 0.15]])
    for _ in range(100):
        integ.step()
    assert _transient_peak(integ.step) < LIMIT


def test_finished_check_allocates_no_array():
    integ = _integrator()
    while integ.progress < 1.0:
        integ.step()
    assert _transient_peak(lambda: integ.finished) < LIMIT
    for _ in range(1000):
        integ.step()
    assert integ.finished
    assert _transient_peak(lambda: integ.finished) < LIMIT
