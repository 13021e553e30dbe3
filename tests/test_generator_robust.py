"""Nothing that passes the Motion validation can crash the generator (findings 1 and 2).

Property, in-process on the virtual clock and the in-process simulated controller: for any motion at the
edges of the validated ranges (tau, alpha, K, damping, weights, number of bases) and any sequence of goal,
tau and stop puts, plays, runs of cycles and late wake-ups (up to a minute), no exception escapes the loop,
the controller never faults, every position it received keeps the velocity, acceleration and jerk limits and
the box, and a stop ends the run. Before the phase floor, a short tau held in SETTLING underflowed the phase
to exactly 0 and ``math.log(0)`` raised in ``Integrator.progress``.

Goals are drawn 5 mm inside the box: a goal on the box itself is the landing's concern (tested with it).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_generator_limits import CFG, WS, check_stream

from dmpd.dmp import Integrator, make_basis
from dmpd.generator import GeneratorLoop, Mode, VirtualClock, make_backend_for
from dmpd.motion import (
    ALPHA_MAX,
    ALPHA_MIN,
    K_MAX,
    K_MIN,
    TAU_MAX,
    TAU_MIN,
    ZETA_MAX,
    ZETA_MIN,
    Motion,
    weight_bounds,
)

DT = CFG.robot.cycle
MARGIN = 0.005
inner = st.tuples(*(st.floats(lo + MARGIN, hi - MARGIN) for lo, hi in zip(WS.min, WS.max, strict=True)))


def edge(lo: float, hi: float, typical: float) -> st.SearchStrategy[float]:
    """The two ends of a validated range, a typical value, or anything in between."""
    return st.one_of(st.sampled_from([lo, hi, typical]), st.floats(lo, hi))


@st.composite
def motions(draw):
    n_bases = draw(st.sampled_from([1, 2, 15, 60, 500]))
    alpha = draw(edge(ALPHA_MIN, ALPHA_MAX, 4.605))
    K = draw(edge(K_MIN, K_MAX, 150.0))
    zeta = draw(edge(ZETA_MIN, ZETA_MAX, 1.0))
    basis = make_basis(n_bases, alpha, draw(st.sampled_from(["time", "phase"])))
    bound = weight_bounds(basis)  # the largest weights the validation allows, basis by basis
    w = draw(st.sampled_from(["zero", "max", "min", "alternating", "random"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    weights = {
        "zero": np.zeros((3, n_bases)),
        "max": np.tile(bound, (3, 1)),
        "min": -np.tile(bound, (3, 1)),
        "alternating": bound * (-1.0) ** np.arange(3 * n_bases).reshape(3, n_bases),
        "random": rng.uniform(-1.0, 1.0, (3, n_bases)) * bound,
    }[w]
    x0, g = draw(inner), draw(inner)
    return Motion(
        "edge",
        weights,
        [K] * 3,
        [2.0 * zeta * np.sqrt(K)] * 3,
        alpha,
        basis,
        list(x0),
        list(g),
        draw(edge(TAU_MIN, TAU_MAX, 2.0)),
    )


taus = edge(TAU_MIN, TAU_MAX, 1.0)
actions = st.lists(
    st.one_of(
        st.tuples(st.just("cycles"), st.integers(1, 300)),
        st.tuples(st.just("goal"), inner.map(list)),
        st.tuples(st.just("tau"), taus),
        st.tuples(st.just("late"), st.sampled_from([1.5 * DT, 10 * DT, 1.0, 12.0, 60.0])),
        st.tuples(st.just("stop"), st.none()),
        st.tuples(st.just("play"), st.one_of(st.none(), taus)),
    ),
    min_size=1,
    max_size=12,
)


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(motion=motions(), tau=st.one_of(st.none(), taus), start=inner, actions=actions)
def test_any_valid_motion_and_any_put_sequence_never_crash_the_generator(motion, tau, start, actions):
    sim = make_backend_for(CFG)
    clock = VirtualClock()
    loop = GeneratorLoop(CFG, sim, None, clock)
    loop.open()
    plan = {"op": "play", "run_id": "p0", "motion": motion.to_dict(), "start": list(start), "tau": tau}
    assert loop.play(plan)
    for i, (what, value) in enumerate(actions):
        if what == "cycles":
            for _ in range(value):
                loop.cycle()
        elif what == "late":
            clock.stall(round(value * 1e9))
            loop.cycle()
        elif what == "stop":
            assert loop.apply_put("stop", b"")
        elif what == "play":
            # (a play while one runs is refused unless it replaces it: this one does)
            again = {"op": "play", "run_id": f"p{i + 1}", "motion": motion.to_dict(), "tau": value}
            assert loop.play({**again, "replace": True})
        else:
            running = loop.mode in (Mode.APPROACH, Mode.PLAYING, Mode.SETTLING)
            # a tau with nothing running is refused (with an error event) and changes nothing
            assert loop.apply_put(what, json.dumps(value).encode()) or (what == "tau" and not running)
        assert loop.mode != Mode.FAULT, loop.fault
        if loop.integ is not None:  # the read-outs that raised before (progress = -ln s / alpha)
            assert 0.0 < loop.integ.s <= 1.0 and 0.0 <= loop.integ.progress <= 1.0
            assert np.all(np.isfinite(loop.integ.x)) and np.all(np.isfinite(loop.integ.xd))
    loop.stop("end of the example")
    for _ in range(round(5.0 / DT)):  # from at most 0.25 m/s a jerk-limited stop takes well under a second
        if loop.mode in (Mode.IDLE, Mode.HOLD) and loop.limiter.at_rest:
            break
        loop.cycle()
    assert loop.mode in (Mode.IDLE, Mode.HOLD) and loop.limiter.at_rest, loop.mode
    assert sim.controller.alarm is None
    p = sim.controller.received
    if len(p) > 16:
        check_stream(p)
    # from the home pose (outside this box) the approach comes straight in; once in, it stays in
    lo, hi = np.array(WS.min) - 1e-6, np.array(WS.max) + 1e-6
    inside = np.all((p >= lo) & (p <= hi), axis=1)
    first = int(np.argmax(inside)) if inside.any() else len(p)
    assert np.all(inside[first:])
    approach = p[: first + 1]
    if len(approach):  # (the controller takes a packet at its next boundary: a one-cycle play may show none)
        assert np.all(approach.max(axis=0) <= np.maximum(p[0], hi))
        assert np.all(approach.min(axis=0) >= np.minimum(p[0], lo))


@settings(max_examples=40, deadline=None)
@given(
    motion=motions(),
    steps=st.lists(
        st.tuples(st.sampled_from([DT, 2 * DT, 1.0, 60.0, 3600.0]), st.floats(0.0, 20.0)),
        min_size=1,
        max_size=50,
    ),
    goals=st.lists(inner.map(list), max_size=5),
    taus=st.lists(taus, max_size=5),
)
def test_the_integrator_alone_never_raises_and_its_phase_stays_positive(motion, steps, goals, taus):
    integ = Integrator(motion, DT)
    integ.start()
    for i, (h, error) in enumerate(steps):
        if goals and i % 3 == 0:
            integ.set_goal(goals[i % len(goals)])
        if taus and i % 4 == 1:
            integ.set_tau(taus[i % len(taus)])
        integ.step(error, h)
        assert 0.0 < integ.s <= 1.0
        assert 0.0 <= integ.progress <= 1.0
        assert np.all(np.isfinite(integ.x)) and np.all(np.isfinite(integ.xdd))
        integ.finished  # noqa: B018 - a read-out that must not raise


def test_a_short_tau_held_for_seconds_after_its_end_keeps_a_positive_phase():
    """The reported case: tau 0.05 s kept stepping for 12 s (in SETTLING, goal puts interrupting the landing)
    then one late wake-up: the phase decays by exp(-0.65) per cycle and reached exactly 0."""
    m = Motion("m", np.zeros((3, 5)), [150.0] * 3, [24.5] * 3, 4.605, make_basis(5, 4.605), [0.4, 0, 0.4],
               [0.42, 0, 0.4], 0.05)  # fmt: skip
    integ = Integrator(m, DT)
    integ.start()
    for k in range(round(12.0 / DT)):
        if k % 7 == 0:
            integ.set_goal([0.42, 0.0, 0.4])
        integ.step(0.0)
    integ.step(0.0, 2.0)
    assert integ.s > 0.0
    assert integ.progress == 1.0  # raised "math domain error"
    integ.finished  # noqa: B018 - a read-out that must not raise
