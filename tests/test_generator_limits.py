"""Property: whatever goals and durations arrive mid-motion, the stream of positions the simulated controller
received never breaks a velocity, acceleration or jerk limit and never leaves the workspace box.

The puts go through ``GeneratorLoop.apply_put``, the code path behind the Zenoh subscribers (the loop test
covers the bus itself): a RingChannel(1) keeps only the newest sample, so a burst sent over the bus would
reach the loop thinned out and the example would not be the one hypothesis chose.

Tolerances: the controller receives each position rounded to 0.001 mm and carried as float32 mm, so each is
off the commanded one by up to q = 0.5 um + 2^-15 mm (half a float32 ulp below 1024 mm). A k-th difference
over one cycle carries up to 2^k q of it: 0.15 mm/s, 0.042 m/s^2 and 11.9 m/s^3 at 7.1 ms, the last more
than half the jerk limit, so a per-cycle third difference alone would prove little. Over a stride of s cycles
the k-th difference divided by (s dt)^k is still a weighted mean of the k-th derivative (a B-spline kernel),
so it obeys the same limit, while the rounding term shrinks as s^-k: at s = 4 the jerk tolerance is 0.19
m/s^3, 1 % of the limit. Both are checked, the per-cycle ones with their honest bound.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dmpd.config import Config, WorkspaceConfig
from dmpd.generator import GeneratorLoop, Mode, VirtualClock, make_backend_for
from dmpd.learn import Demonstration, learn
from dmpd.testing.synthetic import minimum_jerk

# A box the simulated RV-3SB reaches everywhere with the tool down (the default box is larger than its reach).
WS = WorkspaceConfig(min=(0.30, -0.22, 0.25), max=(0.47, 0.22, 0.52))
CFG = dataclasses.replace(Config(), workspace=WS)
DT = CFG.robot.cycle
V, A, J = (np.array(v) for v in (CFG.limits.velocity, CFG.limits.acceleration, CFG.limits.jerk))
Q = 0.5e-6 + 2.0**-15 / 1000.0
STRIDE = 4


def _motion():
    """A 2 s arc with a 10 cm bump in z: near the top of the box the DMP leaves it, the command must not."""
    t = np.linspace(0.0, 2.0, 150)
    s = minimum_jerk(t / 2)
    x = np.array([0.30, -0.15, 0.30]) + np.outer(s, [0.15, 0.3, 0.15])
    x[:, 2] += 0.10 * np.sin(np.pi * s)
    return learn(Demonstration(t, x), "bump", n_bases=12)


MOTION = _motion().to_dict()

points = st.tuples(*(st.floats(lo, hi) for lo, hi in zip(WS.min, WS.max, strict=True)))
changes = st.lists(
    st.tuples(
        st.integers(1, 120),
        st.one_of(
            st.tuples(st.just("goal"), points.map(list)),
            st.tuples(st.just("tau"), st.floats(0.3, 6.0)),
        ),
    ),
    min_size=1,
    max_size=6,
)


def check_stream(p: np.ndarray) -> None:
    for stride in (1, STRIDE):
        q = p[::stride]
        h = stride * DT
        for k, limit in ((1, V), (2, A), (3, J)):
            d = np.abs(np.diff(q, k, axis=0)).max(axis=0) / h**k
            tol = 2**k * Q / h**k
            assert np.all(d <= limit * (1 + 1e-6) + tol), (stride, k, d, limit, tol)


@pytest.mark.slow
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    start=points,
    tau=st.floats(0.5, 4.0),
    changes=changes,
)
def test_random_goal_and_tau_changes_never_break_a_limit_or_leave_the_box(start, tau, changes) -> None:
    sim = make_backend_for(CFG)
    loop = GeneratorLoop(CFG, sim, None, VirtualClock())
    loop.open()
    assert loop.play({"op": "play", "run_id": "h", "motion": MOTION, "start": list(start), "tau": tau})
    for _ in range(2000):
        if loop.mode == Mode.PLAYING:
            break
        loop.cycle()
    for wait, (name, value) in changes:
        for _ in range(wait):
            loop.cycle()
        running = loop.mode in (Mode.APPROACH, Mode.PLAYING, Mode.SETTLING)
        # a tau put once the run has ended is refused by design (a duration belongs to a run)
        assert loop.apply_put(name, json.dumps(value).encode()) or (name == "tau" and not running)
    for _ in range(700):
        if loop.mode == Mode.IDLE:
            break
        loop.cycle()
    loop.stop()
    for _ in range(100):
        loop.cycle()
    assert loop.mode in (Mode.IDLE, Mode.HOLD), loop.fault
    assert sim.controller.alarm is None
    p = sim.controller.received
    check_stream(p)
    # from the home pose (outside this box) the approach comes straight in; once in, it stays in
    lo, hi = np.array(WS.min) - Q, np.array(WS.max) + Q
    inside = np.all((p >= lo) & (p <= hi), axis=1)
    first = int(np.argmax(inside))
    assert inside[first] and np.all(inside[first:])
    home, approach = p[0], p[: first + 1]
    assert np.all(approach.max(axis=0) <= np.maximum(home, hi))
    assert np.all(approach.min(axis=0) >= np.minimum(home, lo))
