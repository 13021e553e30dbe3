"""dmpctl ack recovers dmpd's in-process simulated controller once its alarm's cause is gone (its reset, as an
operator's RESET of a real controller), and its out_of_reach alarm says what failed: the generator loop as
the daemon builds it (the config's backend), on a virtual clock, driven across the wrist singularity."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dmpd.config import Config, RobotConfig
from dmpd.generator import GeneratorLoop, Mode, VirtualClock, make_backend_for
from dmpd.learn import Demonstration, learn
from dmpd.testing.synthetic import minimum_jerk

ACROSS = ([0.30, -0.25, 0.20], [0.45, 0.25, 0.20])
"""A straight line at z 0.2 m through the band where the flange-down wrist is singular (J5 = 0)."""


def _line(a, b, name: str):
    t = np.linspace(0.0, 2.0, 60)
    s = minimum_jerk(t / 2.0)[:, None]
    a, b = np.asarray(a), np.asarray(b)
    return learn(Demonstration(t, a + s * (b - a)), name, n_bases=10)


class Loop:
    def __init__(self, config: Config) -> None:
        self.messages: list[dict] = []
        self.sim = make_backend_for(config)  # what the generator process builds from the daemon's config
        self.loop = GeneratorLoop(config, self.sim, None, VirtualClock(), on_message=self.messages.append)
        self.loop.open()

    def run_until(self, predicate, limit: int = 3000) -> None:
        for _ in range(limit):
            if predicate():
                return
            self.loop.cycle()
        raise AssertionError(f"not reached within {limit} cycles (mode {self.loop.mode.value})")

    def ops(self, op: str) -> list[dict]:
        return [m for m in self.messages if m["op"] == op]

    def fault_across_the_band(self) -> str:
        a, b = ACROSS
        self.loop.play({"run_id": "r1", "motion": _line(a, b, "across").to_dict(), "start": a})
        self.run_until(lambda: self.loop.mode == Mode.FAULT)
        return str(self.loop.fault)


def _config(**robot) -> Config:
    return dataclasses.replace(Config(), robot=RobotConfig(**robot))


def test_the_out_of_reach_alarm_says_the_orientation_was_not_reached_at_j5_near_zero() -> None:
    fault = Loop(_config()).fault_across_the_band()
    assert "out_of_reach" in fault and "orientation not reached" in fault, fault
    assert "J5 at " in fault and "singular" in fault and "residual" not in fault


def test_ack_resets_the_in_process_simulator_and_plays_again() -> None:
    h = Loop(_config())  # robot.sim_reset_on_ack: true, the default
    h.fault_across_the_band()
    assert not h.sim.controller.active  # the alarm stopped its program, as on a real controller
    h.loop.acknowledge("a1")
    h.run_until(lambda: h.ops("acked"), 50)
    (acked,) = h.ops("acked")
    assert acked["ok"] and acked["mode"] == "IDLE" and "out_of_reach" in acked["cleared"], acked
    assert h.sim.controller.alarm is None
    # IDLE where the arm stopped; a play from there (back out of the band) runs to its goal
    here = h.loop.limiter.position
    assert here == pytest.approx(h.loop.robot.feedback_pose[:3].tolist(), abs=1e-6)
    away = [0.40, 0.0, 0.35]
    h.loop.play({"run_id": "r2", "motion": _line(here, away, "away").to_dict(), "goal": away})
    h.run_until(lambda: len(h.ops("finished")) == 2)
    assert h.loop.fault is None and not h.ops("finished")[-1]["stopped"]


def test_without_reset_on_ack_the_simulator_stays_faulted_as_a_real_controller() -> None:
    h = Loop(_config(sim_reset_on_ack=False))
    h.fault_across_the_band()
    h.loop.acknowledge("a1")
    h.run_until(lambda: h.ops("acked"), 2000)
    assert not h.ops("acked")[0]["ok"] and "does not answer" in h.loop.fault
