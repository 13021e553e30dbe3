"""Temporal coupling: a demonstration faster than the limits is played on its own path, within every limit,
without a stall, and lands by the landing rule; goal and tau changes mid-motion converge without a
velocity jump; the switch turns it off; the per-cycle step allocates no array.

In-process: the real generator loop on the in-process simulated controller with the virtual clock; what is
checked is the stream of positions the controller received (rounded to 0.001 mm, float32 mm, see
test_generator_limits for the tolerances of finite differences).
"""

from __future__ import annotations

import dataclasses
import json
import tracemalloc

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, assume, given, reject, settings
from hypothesis import strategies as st

from dmpd.config import Config, GeneratorConfig, WorkspaceConfig
from dmpd.dmp import Integrator
from dmpd.dmp.temporal import TemporalCoupling
from dmpd.generator import GeneratorLoop, Mode, VirtualClock, make_backend_for
from dmpd.learn import Demonstration, learn, reproduce
from dmpd.testing.synthetic import distance_to_path

WS = WorkspaceConfig(min=(0.30, -0.22, 0.25), max=(0.47, 0.22, 0.52))
CFG = dataclasses.replace(Config(), workspace=WS)
OFF = dataclasses.replace(CFG, generator=GeneratorConfig(temporal_coupling=False))
DT = CFG.robot.cycle
V, A, J = (np.array(v) for v in (CFG.limits.velocity, CFG.limits.acceleration, CFG.limits.jerk))
Q = 0.5e-6 + 2.0**-15 / 1000.0
STRIDE = 4


def _demo(seed: int, ratio: float) -> Demonstration:
    """A random smooth 3-D path (a minimum-jerk line plus two random bumps) timed so that its peak axis
    speed is ``ratio`` times the velocity limit."""
    rng = np.random.default_rng(seed)
    start = rng.uniform([0.33, -0.15, 0.30], [0.36, -0.05, 0.34])
    travel = rng.uniform([0.02, 0.15, -0.02], [0.08, 0.25, 0.08])
    bumps = rng.uniform(-0.05, 0.05, (2, 3))
    u = np.linspace(0.0, 1.0, 400)
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    x = start + np.outer(s, travel)
    x += np.outer(np.sin(np.pi * s), bumps[0]) + np.outer(np.sin(2 * np.pi * s) * np.sin(np.pi * s), bumps[1])
    # well inside the box (a path through a wall is another test's business): shrink about the box centre
    centre, half = (np.add(WS.min, WS.max) / 2), (np.subtract(WS.max, WS.min) / 2 - 0.03)
    x = centre + (x - centre) * min(1.0, float((half / np.abs(x - centre).max(axis=0)).min()))
    peak = np.abs(np.gradient(x, u, axis=0)).max()
    move = peak / (ratio * V[0])
    return Demonstration(u * move, x)


def _play(motion, config: Config = CFG, puts=()):
    """Play from motion.x0 (approached first) to the end; ``puts``: (progress, key, value) applied once
    the DMP's phase passed that progress. Returns (received positions from the start of PLAYING, limited
    fraction, loop)."""
    sim = make_backend_for(config)
    loop = GeneratorLoop(config, sim, None, VirtualClock())
    loop.open()
    assert loop.play({"op": "play", "run_id": "t", "motion": motion.to_dict(), "start": list(motion.x0)})
    for _ in range(3000):
        if loop.mode == Mode.PLAYING:
            break
        loop.cycle()
    first = len(sim.controller.received) - 1
    pending = list(puts)
    limited = cycles = 0
    while loop.mode in (Mode.PLAYING, Mode.SETTLING) and cycles < 6000:
        if pending and loop.integ is not None and loop.integ.progress >= pending[0][0]:
            _, key, value = pending.pop(0)
            assert loop.apply_put(key, json.dumps(value).encode())
        loop.cycle()
        cycles += 1
        limited += loop.limiter.limited
    assert loop.mode == Mode.IDLE, loop.mode
    for _ in range(round(0.6 / DT)):  # idle: the hold position goes on (the landing rule looks 0.5 s on)
        loop.cycle()
    assert sim.controller.alarm is None
    return sim.controller.received[first:], limited / cycles, loop


def _overshoot(x: np.ndarray, goal: np.ndarray) -> float:
    """How far a path moves away from its goal again after it first came within 2 mm of it (m)."""
    d = np.linalg.norm(x - goal, axis=1)
    near = np.nonzero(d < 2e-3)[0]
    return float(d[near[0] :].max() - d[near[0]]) if len(near) else float("inf")


def check_limits(p: np.ndarray) -> None:
    for stride in (1, STRIDE):
        q, h = p[::stride], stride * DT
        for k, limit in ((1, V), (2, A), (3, J)):
            d = np.abs(np.diff(q, k, axis=0)).max(axis=0) / h**k
            assert np.all(d <= limit * (1 + 1e-6) + 2**k * Q / h**k), (stride, k, d)


def check_landing(p: np.ndarray, goal: np.ndarray) -> None:
    """Once the speed fell below 5 % of the peak it never exceeds it again, and the command is at rest
    within 0.01 mm of the goal no later than 0.5 s after that moment. The moment is the landing's: the
    first below 5 % after the play last moved at a tenth of its peak (a random path may slow down on the way
    too, as the taught motion did)."""
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / DT
    peak = speed.max()
    last_fast = int(np.nonzero(speed > 0.1 * peak)[0][-1])
    k5 = last_fast + int(np.argmax(speed[last_fast:] < 0.05 * peak))
    assert np.all(speed[k5:] <= 0.05 * peak + 2 * Q / DT)
    k_rest = k5 + int(0.5 / DT)
    assert k_rest < len(p)
    assert np.linalg.norm(p[k_rest] - goal) <= 1e-5
    assert np.all(np.abs(p[k_rest:] - p[k_rest]) <= 2 * Q)


def check_no_stall(p: np.ndarray) -> None:
    """Between the start of motion and the landing the speed never drops to ~0 (1 % of the peak)."""
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / DT
    peak = speed.max()
    moving = np.nonzero(speed > 0.05 * peak)[0]
    assert speed[moving[0] : moving[-1]].min() > 0.01 * peak


@settings(
    max_examples=6,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
    phases=[Phase.explicit, Phase.generate],  # a shrink replays whole plays: minutes for no new insight
    derandomize=True,  # the same examples in every run (CI); other seeds: --hypothesis-seed (see the docs)
)
@given(seed=st.integers(0, 10_000), ratio=st.sampled_from([0.7, 1.3, 2.0, 3.5]))
def test_a_demonstration_is_played_on_its_path_within_the_limits_and_lands(seed, ratio) -> None:
    try:
        motion = learn(_demo(seed, ratio), "fast", n_bases=20)
    except ValueError:  # the learner refuses a path that returns to its start (not this test's business)
        reject()
    assume(motion.tau >= 0.3)  # a hand demonstration, not a 25 ms twitch of the random generator
    roll = reproduce(motion, dt=0.0005, duration=4 * motion.tau)
    # A reproduction that overshoots its goal and comes back slows below 5 % at the turn, millimetres away:
    # it cannot be played on its path and meet the landing rule (docs/generator.md, "The landing").
    assume(_overshoot(roll.x, motion.g) <= 1e-3)
    p, _, _ = _play(motion)
    assert distance_to_path(p, roll.x).max() <= 1e-3
    check_limits(p)
    check_no_stall(p)
    check_landing(p, motion.g)
    # how often ruckig still changed the target is reported by the benchmark (bench/bench_played.py), not
    # asserted: on some random paths its 2-cycle follow chatters at a wall-free, in-limit target too


def test_without_temporal_coupling_a_fast_demonstration_leaves_its_path() -> None:
    # the comparison the switch is for: phase stopping alone lets the limiter cut corners
    motion = learn(_demo(3, 2.0), "fast", n_bases=20)
    roll = reproduce(motion, dt=0.0005, duration=4 * motion.tau)
    p_on, _, _ = _play(motion)
    p_off, _, _ = _play(motion, OFF)
    assert distance_to_path(p_on, roll.x).max() <= 1e-3
    assert distance_to_path(p_off, roll.x).max() > 3e-3


def test_the_time_scaling_is_in_the_status_and_below_one_for_a_fast_demonstration() -> None:
    motion = learn(_demo(5, 3.0), "fast", n_bases=20)
    sim = make_backend_for(CFG)
    messages: list[dict] = []
    loop = GeneratorLoop(CFG, sim, None, VirtualClock(), on_message=messages.append)
    loop.open()
    assert loop.play({"op": "play", "run_id": "s", "motion": motion.to_dict(), "start": list(motion.x0)})
    scales = []
    for _ in range(3000):
        loop.cycle()
        if loop.mode == Mode.IDLE and scales:
            break
        st_ = loop.status()
        if st_["time_scale"] is not None:
            scales.append(st_["time_scale"])
            assert st_["tau_eff"] == pytest.approx(st_["tau"] / st_["time_scale"])
    assert 0.0 < min(scales) < 1 / 3.0 + 0.05 and max(scales) <= 1.0
    assert loop.status()["time_scale"] is None  # idle: no DMP runs
    off = GeneratorLoop(OFF, make_backend_for(OFF), None, VirtualClock())
    off.open()
    assert off.play({"op": "play", "run_id": "o", "motion": motion.to_dict(), "start": list(motion.x0)})
    for _ in range(3000):
        off.cycle()
        if off.mode == Mode.PLAYING:
            break
    assert off.mode == Mode.PLAYING and off.status()["time_scale"] == 1.0


@pytest.mark.parametrize(
    "key,value",
    [
        ("goal", [0.42, 0.12, 0.45]),
        ("goal", [0.34, -0.18, 0.30]),
        ("tau", 0.4),
        ("tau", 4.0),
        ("obstacles", [[0.40, 0.02, 0.40]]),
    ],
)
def test_goal_and_tau_changes_mid_motion_converge_without_a_velocity_jump(key, value) -> None:
    motion = learn(_demo(11, 2.0), "fast", n_bases=20)
    p, _, _ = _play(motion, puts=[(0.4, key, value)])
    goal = np.array(value) if key == "goal" else motion.g
    assert np.linalg.norm(p[-1] - goal) <= 5e-4
    check_limits(p)  # the acceleration bound by differences: no velocity jump anywhere


@pytest.mark.parametrize("factor", [0.6, 2.0])
def test_a_tau_put_plays_the_same_path_in_another_time(factor) -> None:
    # A DMP's tau is a time scaling of one path: with coupling a tau put changes only r's bound (the
    # integrator keeps its nominal tau), so the play stays on the reproduction, reaches its new speed
    # within the limits and needs no new look-ahead. Changing the integrator's tau mid-motion instead keeps
    # its velocity in the old time: the DMP leaves its path for a while.
    motion = learn(_demo(7, 0.6), "slow", n_bases=20)
    roll = reproduce(motion, dt=0.0005, duration=4 * motion.tau)
    tau = factor * motion.tau
    p, _, _ = _play(motion, puts=[(0.35, "tau", tau)])
    assert distance_to_path(p, roll.x).max() <= 5e-5
    check_limits(p)
    check_landing(p, motion.g)


def test_the_coupled_step_allocates_no_array() -> None:
    motion = learn(_demo(2, 2.0), "fast", n_bases=20)
    integ, scout = Integrator(motion, DT), Integrator(motion, DT)
    coupling = TemporalCoupling(integ, scout, (0.25,) * 3, (2.0,) * 3, (20.0,) * 3, 4 * motion.tau + 2)
    integ.start()
    coupling.begin(0.0)
    for _ in range(300):  # the look-ahead done (planned off the cycle, in slices)
        coupling.plan_ahead(lambda: True, points=8)
        coupling.advance(DT)
    assert coupling.planned
    coupling.advance(DT)

    def measure() -> int:
        tracemalloc.start()
        try:
            worst = 0
            for _ in range(200):
                base, _ = tracemalloc.get_traced_memory()
                tracemalloc.reset_peak()
                coupling.advance(DT, 0.9)
                worst = max(worst, tracemalloc.get_traced_memory()[1] - base)
        finally:
            tracemalloc.stop()
        return worst

    # the least of three measures: tracemalloc traces every thread, and one an earlier test left running may
    # allocate during one of them (1956 bytes once in CI); an allocation of the step's own shows in each
    worst = min(measure() for _ in range(3))
    # Python floats only: the step's ~20 scalar locals (24 bytes each) live at once; the arrays it writes
    # are all preallocated (a missing out= would add at least one (3,) or (3, 3) array, 120-200 bytes,
    # per call, and a (3, 6) temporary of the interpolation 256)
    assert worst < 700


def _velocity_bound(motion) -> float:
    """A lower bound on any play of the motion's path to its 5 % point (s): at every point of the
    reproduction the path speed is at most the taught one and at most V on each axis, so dsigma/dt <=
    min(1, min_i V_i / |x'_i|)."""
    roll = reproduce(motion, dt=0.001)
    speed = np.linalg.norm(roll.xd, axis=1)
    k = int(speed.argmax())
    k5 = k + int(np.nonzero(speed[k:] < 0.05 * speed[k])[0][0])
    return float(np.maximum(1.0, (np.abs(roll.xd[:k5]) / V).max(axis=1)).sum() * 0.001)


@pytest.mark.parametrize(("seed", "ratio", "within"), [(5, 3.0, 1.85), (9, 3.5, 1.61)])
def test_a_fast_play_is_not_held_below_its_profile_after_a_slow_stretch(seed, ratio, within) -> None:
    # The profile's kinks are rounded over a window of real time; its floor of 4 points of nominal time
    # was 16 points of real time at r = 0.25 and held the play at the slow stretch's speed long before and
    # after it (play / bound 1.917 and 1.641 here then, 1.797 and 1.582 with a floor of 2 points).
    motion = learn(_demo(seed, ratio), "fast", n_bases=20)
    roll = reproduce(motion, dt=0.0005, duration=4 * motion.tau)
    p, limited, _ = _play(motion)
    p = np.asarray(p)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / DT
    k = int(speed.argmax())
    play = (k + int(np.nonzero(speed[k:] < 0.05 * speed[k])[0][0]) + 1) * DT
    assert play <= within * _velocity_bound(motion)
    assert limited <= 0.01
    assert distance_to_path(p, roll.x).max() <= 0.2e-3
    check_limits(p)
