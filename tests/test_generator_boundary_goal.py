"""A goal exactly on the workspace box (a face, an edge, a corner) lands and the run finishes; a run that
cannot finish within its bound ends with an error event and a smooth stop instead of staying in SETTLING.

Found by the validation of goals at the box: the goal check accepts ``min <= g <= max``, but the limiter's
wall check took ruckig's report that the stop from a state ending at rest *on* the wall reaches the wall
widened by 1 nm (a tangency within ruckig's own tolerance) as leaving the box, so the last micrometres were
braked away every cycle and most such plays stayed in SETTLING forever.
"""

from __future__ import annotations

import dataclasses
import json
import queue

import numpy as np
import pytest

from dmpd.config import Config, GeneratorConfig, WorkspaceConfig
from dmpd.generator import GeneratorLoop, Mode, VirtualClock, make_backend_for
from dmpd.learn import Demonstration, learn

# A box the simulated RV-3SB reaches everywhere with the tool down.
WS = WorkspaceConfig(min=(0.30, -0.22, 0.25), max=(0.47, 0.22, 0.52))
CFG = dataclasses.replace(Config(), workspace=WS)
START = [0.35, 0.0, 0.35]
LANDED = 2e-6  # the controller's 0.001 mm rounding, float32 in mm
TAU = 2.0
GOALS = [
    [0.47, 0.22, 0.52],  # corners
    [0.30, -0.22, 0.25],
    [0.30, 0.22, 0.52],
    [0.47, 0.22, 0.25],
    [0.40, 0.22, 0.40],  # faces
    [0.40, 0.00, 0.52],
    [0.35, 0.10, 0.25],
    [0.47, -0.22, 0.30],  # edges
    [0.42, 0.05, 0.52],
    [0.30, 0.22, 0.40],
]


@pytest.fixture(scope="module")
def motion() -> dict:
    t = np.linspace(0.0, TAU, 150)
    u = t / TAU
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    x = np.array([0.32, -0.10, 0.30]) + np.outer(s, [0.12, 0.25, 0.15])
    x[:, 2] += 0.05 * np.sin(np.pi * s)
    return learn(Demonstration(t, x), "boundary", n_bases=12).to_dict()


def _run(config: Config, motion: dict, goal: list[float], limit: int = 3000, session=None):
    sim = make_backend_for(config)
    messages: list[dict] = []
    loop = GeneratorLoop(config, sim, session, VirtualClock(), on_message=messages.append)
    loop.open()
    assert loop.play({"op": "play", "run_id": "b", "motion": motion, "start": START, "goal": goal})
    for _ in range(limit):
        if loop.mode in (Mode.IDLE, Mode.HOLD):
            break
        loop.cycle()
    return loop, sim, messages


@pytest.mark.parametrize("goal", GOALS, ids=[str(g) for g in GOALS])
def test_a_goal_on_the_box_lands_and_finishes(motion, goal) -> None:
    loop, sim, messages = _run(CFG, motion, goal)
    assert loop.mode == Mode.IDLE, f"still {loop.mode.value}"
    (finished,) = [m for m in messages if m["op"] == "finished"]
    assert not finished["stopped"] and finished["final_error"] < LANDED
    received = sim.controller.received
    np.testing.assert_allclose(received[-1], goal, atol=LANDED)
    lo, hi = np.array(WS.min) - LANDED, np.array(WS.max) + LANDED
    inside = np.all((received >= lo) & (received <= hi), axis=1)
    assert np.all(inside[int(np.argmax(inside)) :])  # once in (from the home pose above it), never out


def test_a_run_that_cannot_finish_in_its_bound_ends_with_an_error_and_stops(motion, zenoh_pair) -> None:
    daemon, client = zenoh_pair
    events: queue.Queue[dict] = queue.Queue()
    sub = daemon.declare_subscriber("dmp/events", lambda s: events.put(json.loads(s.payload.to_bytes())))
    # a bound of 0.01 tau (at least 0.01 s): no landing fits in it, so the run must end by the bound
    config = dataclasses.replace(CFG, generator=GeneratorConfig(settle_timeout=0.01))
    loop, sim, messages = _run(config, motion, [0.40, 0.10, 0.40], session=client)
    assert loop.mode == Mode.HOLD
    (finished,) = [m for m in messages if m["op"] == "finished"]
    assert finished["stopped"]
    assert any(m["op"] == "status" and m["mode"] == "STOPPING" for m in messages)
    while True:  # the error event arrives over loopback; a missing one fails by the queue's timeout
        ev = events.get(timeout=5.0)
        if ev["level"] == "error":
            break
    assert "did not land" in ev["message"]
    assert sim.controller.alarm is None
    loop.close()
    sub.undeclare()
