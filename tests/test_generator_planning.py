"""Temporal coupling planned off the cycle: the look-ahead and its profile are computed in the idle time after
a cycle's command is sent (never in the cycle's own compute), in slices bounded by the time left before the
next deadline; a goal put's new profile is in use within a few cycles. (A play's duration known before it
plays: the dry run, tests/test_dry_run.py.)

In-process: the real generator loop on the in-process simulated controller with the virtual clock, and the
coupling on its own with an idle budget given slice by slice.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_generator_temporal_coupling import CFG, DT, A, J, V, _demo, _play, check_limits

import dmpd.dmp.temporal as temporal
from dmpd.dmp import Integrator
from dmpd.dmp.temporal import PLAN_LEAD, SCOUT_CHUNK, TemporalCoupling
from dmpd.learn import Demonstration, learn


@pytest.fixture(scope="module")
def fast():
    return learn(_demo(3, 2.0), "fast", n_bases=20)


def test_the_cycle_never_plans_the_look_ahead_after_a_put(fast, monkeypatch) -> None:
    # Every scout step and every profile happens outside the cycle's own work (the mode's state machine,
    # where the DMP is stepped and the command made): before, the look-ahead grew by 4 points and the
    # profile was recomputed inside the cycle, 100-370 us of its compute.
    in_cycle = {"now": False, "scout": 0, "profile": 0, "idle scout": 0, "idle profile": 0}
    profile = temporal.max_time_scaling

    def counted_profile(*args, **kwargs):
        in_cycle["profile" if in_cycle["now"] else "idle profile"] += 1
        return profile(*args, **kwargs)

    monkeypatch.setattr(temporal, "max_time_scaling", counted_profile)
    from dmpd.generator import GeneratorLoop, Mode, VirtualClock, make_backend_for

    loop = GeneratorLoop(CFG, make_backend_for(CFG), None, VirtualClock())
    loop.open()
    assert loop.play({"op": "play", "run_id": "t", "motion": fast.to_dict(), "start": list(fast.x0)})
    advance = loop._advance

    def cycle_work(elapsed):
        in_cycle["now"] = True
        try:
            return advance(elapsed)
        finally:
            in_cycle["now"] = False

    loop._advance = cycle_work
    while loop.mode != Mode.PLAYING:
        loop.cycle()
    scout = loop.coupling.scout
    step = scout.step

    def counted_step(*args):
        in_cycle["scout" if in_cycle["now"] else "idle scout"] += 1
        return step(*args)

    scout.step = counted_step
    goal = (np.asarray(fast.g) + np.array([0.0, 0.02, 0.01])).tolist()
    put = False
    while loop.mode in (Mode.PLAYING, Mode.SETTLING):
        if not put and loop.integ.progress >= 0.3:
            assert loop.apply_put("goal", json.dumps(goal).encode())
            put = True
        loop.cycle()
    assert put and loop.mode == Mode.IDLE
    assert in_cycle["idle scout"] > 0 and in_cycle["idle profile"] > 0  # it did plan, off the cycle
    assert in_cycle["scout"] == 0 and in_cycle["profile"] == 0


def test_a_goal_put_is_followed_on_its_new_profile_from_the_next_cycle(fast) -> None:
    # The put's profile comes into use after one cycle on the old one (before: 6, the look-ahead growing by
    # 4 points a cycle to 24 first, the old profile in use meanwhile).
    from dmpd.generator import GeneratorLoop, Mode, VirtualClock, make_backend_for

    goal = (np.asarray(fast.g) + np.array([0.0, 0.03, 0.02])).tolist()
    sim = make_backend_for(CFG)
    loop = GeneratorLoop(CFG, sim, None, VirtualClock())
    loop.open()
    assert loop.play({"op": "play", "run_id": "t", "motion": fast.to_dict(), "start": list(fast.x0)})
    while loop.mode != Mode.PLAYING or loop.integ.progress < 0.4:
        loop.cycle()
    first = len(sim.controller.received) - 1
    plans = loop.coupling.plans
    assert loop.apply_put("goal", json.dumps(goal).encode())
    loop.cycle()
    assert loop.coupling.plans == plans + 1 and loop.coupling.plan_cycles == 1
    while loop.mode in (Mode.PLAYING, Mode.SETTLING):
        loop.cycle()
    p = np.asarray(sim.controller.received[first:])
    assert np.linalg.norm(p[-1] - goal) <= 5e-4
    check_limits(p)


def _count_steps(integ: Integrator) -> dict[str, int]:
    """Count ``integ``'s steps from now on (``["n"]``): how much look-ahead a call computed."""
    steps = {"n": 0}
    step = integ.step

    def counted_step(*args):
        steps["n"] += 1
        return step(*args)

    integ.step = counted_step
    return steps


@pytest.mark.parametrize("slices", [1, 3])
def test_a_planning_cut_into_few_slices_a_cycle_still_plays_within_the_limits(fast, slices) -> None:
    # An idle time that allows only `slices` slices of the planning per cycle (a short cycle, a busy one):
    # each call computes no more than that, the play waits for its profile where the knowledge ends, and
    # every command stays within the limits and lands on the goal.
    integ, scout = Integrator(fast, DT), Integrator(fast, DT)
    coupling = TemporalCoupling(integ, scout, tuple(V), tuple(A), tuple(J), 4 * fast.tau + 2)
    integ.start()
    coupling.begin(0.0)
    steps = _count_steps(scout)
    xs = []
    for _ in range(round(6.0 / DT)):
        budget = {"left": slices}

        def more_time(budget=budget) -> bool:
            budget["left"] -= 1
            return budget["left"] >= 0

        before = steps["n"]
        coupling.plan_ahead(more_time)
        assert steps["n"] - before <= slices * SCOUT_CHUNK
        coupling.advance(DT)
        xs.append(coupling.x.copy())
        if integ.finished and np.linalg.norm(coupling.v) < 1e-6:
            break
    assert coupling.planned
    x = np.asarray(xs)
    assert np.linalg.norm(x[-1] - fast.g) <= 1e-3
    for k, limit in ((1, V), (2, A), (3, J)):
        d = np.abs(np.diff(x, k, axis=0)).max(axis=0) / DT**k
        assert np.all(d <= limit * 1.001), (k, d)


def test_a_goal_put_on_a_fast_play_keeps_the_limiter_out() -> None:
    # 3.5x the velocity limit, a goal put at 40 %: the DMP's own jerk near its end is beyond the online
    # share on an axis where the time scale hardly acts; chasing that bound stopped the time within a few
    # cycles and the limiter changed the command in 4.4 % of the cycles
    motion = learn(_demo(9, 3.5), "fast", n_bases=20)
    goal = (np.asarray(motion.g) + np.array([0.0, 0.03, 0.02])).tolist()
    p, limited, _ = _play(motion, puts=[(0.4, "goal", goal)])
    assert limited <= 0.01
    assert np.linalg.norm(np.asarray(p[-1]) - goal) <= 5e-4
    check_limits(np.asarray(p))


def test_a_long_motion_is_looked_ahead_a_bounded_stretch_per_put(fast) -> None:
    # A 40 s play with a goal put every 15 cycles: each put's look-ahead is at most PLAN_LEAD points
    # (7.3 s of nominal time) ahead of the play, not the whole rest of the motion (its horizon is 162 s).
    from dmpd.generator import GeneratorLoop, Mode, VirtualClock, make_backend_for

    loop = GeneratorLoop(CFG, make_backend_for(CFG), None, VirtualClock())
    loop.open()
    play = {"op": "play", "run_id": "t", "motion": fast.to_dict(), "start": list(fast.x0), "tau": 40.0}
    assert loop.play(play)
    while loop.mode != Mode.PLAYING:
        loop.cycle()
    scout = loop.coupling.scout
    steps = _count_steps(scout)
    goals = [np.asarray(fast.g) + np.array([0.0, d, 0.0]) for d in (0.01, -0.01)]
    per_put = []
    for k in range(8):
        before = steps["n"]
        assert loop.apply_put("goal", json.dumps(goals[k % 2].tolist()).encode())
        for _ in range(15):
            loop.cycle()
        per_put.append(steps["n"] - before)
        assert loop.mode == Mode.PLAYING and loop.coupling.plans >= k + 1
    assert max(per_put) <= PLAN_LEAD + SCOUT_CHUNK  # scout points (one step each)
    assert min(per_put) >= PLAN_LEAD - SCOUT_CHUNK  # it did look that far ahead


def test_a_goal_put_on_an_arc_at_the_velocity_limit_keeps_the_limiter_out() -> None:
    # The coupled play runs an axis at up to 0.97 V; the limiter passed the DMP through only while the
    # stream's first difference stayed within 0.9 V, and after a goal put it planned (and changed the
    # target) in 8.3 % of this play's cycles. The stream still keeps V (check_limits).
    t = np.linspace(0.0, 1.0, 300)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    x = np.array([0.33, -0.15, 0.30]) + np.outer(s, [0.10, 0.30, 0.05])
    x[:, 2] += 0.12 * np.sin(np.pi * s)
    peak = np.abs(np.gradient(x, t, axis=0)).max()
    motion = learn(Demonstration(t * peak / (4.0 * V[0]), x), "arc", n_bases=20)
    goal = (np.asarray(motion.g) + np.array([0.0, 0.03, 0.02])).tolist()
    p, limited, _ = _play(motion, puts=[(0.4, "goal", goal)])
    assert limited <= 0.01
    assert np.linalg.norm(np.asarray(p[-1]) - goal) <= 5e-4
    check_limits(np.asarray(p))
