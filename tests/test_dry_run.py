"""The dry run (dmpctl play --dry-run, Client.dry_run): the plan the generator would run, and nothing moves; a
play whose plan is not feasible is refused before a MOVE leaves the hold, with the plan's reason; dry run and
play agree on feasibility across a grid of goals in the default box, and on the duration. A running dmpd
whose generator talks MXT over UDP to the simulated controller (its own clock, in a thread here), over real
Zenoh on loopback; and dmpd with its default config (the in-process simulated controller)."""

from __future__ import annotations

import json
import queue
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from arm_helpers import UdpRig
from conftest import free_port
from daemon_helpers import DaemonProcess, ctl, running_daemon

from dmpctl.client import Client
from dmpd.config import Config
from dmpd.generator.dryrun import dry_run
from dmpd.learn import Demonstration, learn
from dmpd.robot.simserver import SimServer
from dmpd.store import MotionStore
from dmpd.testing.synthetic import minimum_jerk

DT = Config().robot.cycle
ACROSS = ([0.30, -0.25, 0.20], [0.45, 0.25, 0.20])
"""A straight line at z 0.2 m through the band where the flange-down wrist is singular (J5 = 0)."""
START = [0.40, 0.0, 0.35]
GRID = [[x, y, z] for x in (0.30, 0.48) for y in (-0.25, 0.0, 0.25) for z in (0.14, 0.40)]
"""Goals in the default box (x 0.28..0.50, y -0.28..0.28, z 0.12..0.52), some of them in the singular band."""


def _line(a, b, name: str, seconds: float = 1.5):
    t = np.linspace(0.0, seconds, 50)
    s = minimum_jerk(t / seconds)[:, None]
    a, b = np.asarray(a), np.asarray(b)
    return learn(Demonstration(t, a + s * (b - a)), name, n_bases=10)


def _library(tmp) -> None:
    store = MotionStore(tmp / "motions")
    store.save(_line(*ACROSS, "across"), [])
    store.save(_line(START, [0.45, 0.10, 0.38], "step"), [])


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[DaemonProcess, SimServer]]:
    """dmpd whose generator talks UDP to the simulated controller in a thread here (what it received is
    read directly)."""
    tmp = tmp_path_factory.mktemp("dry_run_udp")
    _library(tmp)
    server = SimServer(cycle=DT, timeout_cycles=-1).start()
    robot = {"backend": "melfa", "port": server.port, "alarm_bit_top": 900, "lost_after": 0.25}
    try:
        with running_daemon(tmp, free_port(), robot=robot) as d:
            d.wait_generator()
            yield d, server
    finally:
        server.stop()


class Events:
    def __init__(self, d: DaemonProcess) -> None:
        assert d.session is not None
        self.q: queue.Queue[tuple[float, dict[str, Any]]] = queue.Queue()
        self._sub = d.session.declare_subscriber(
            "dmp/events", lambda s: self.q.put((time.monotonic(), json.loads(s.payload.to_bytes())))
        )

    def wait(self, **match: Any) -> tuple[float, dict[str, Any]]:
        while True:
            at, e = self.q.get(timeout=30)
            if all(e.get(k) == v for k, v in match.items()):
                return at, e

    def close(self) -> None:
        self._sub.undeclare()


def test_a_path_through_the_singular_band_is_refused_before_a_move_leaves_the_hold(rig, capsys) -> None:
    d, server = rig
    with Client(d.endpoint) as c:
        plan = c.dry_run("across", start=ACROSS[0])
    assert plan["feasible"] is False and plan["failure"]["what"] == "singularity", plan["reason"]
    assert plan["failure"]["joint"] == 5 and abs(plan["failure"]["value_deg"]) < 5.0
    assert "J5 at " in plan["reason"] and "singularity_margin_deg" in plan["reason"]
    assert plan["joints"]["min_abs_j5_deg"] < 5.0
    held = len(server.controller.received_mm)
    code, out, err = ctl(d, capsys, "play", "across", "--start", *map(str, ACROSS[0]))
    assert code == 1 and "not feasible" in err and plan["reason"] in err, err
    ok, st = d.get("dmp/status")
    assert ok and st["mode"] in ("IDLE", "HOLD") and st["run_id"] is None
    moves = np.array(server.controller.received_mm[held:] or server.controller.received_mm[-1:])
    assert np.abs(moves - moves[0]).max() < 1e-3  # only the hold went out (mm), not one step of the plan
    code, out, _ = ctl(d, capsys, "--json", "play", "across", "--start", *map(str, ACROSS[0]), "--dry-run")
    doc = json.loads(out)
    assert code == 1 and doc["feasible"] is False and doc["reason"] == plan["reason"]


@pytest.fixture(scope="module")
def default_daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    """dmpd as the README starts it: the default config (in-process simulated controller, the default box)."""
    tmp = tmp_path_factory.mktemp("dry_run_default")
    _library(tmp)
    with running_daemon(tmp, free_port()) as d:
        d.wait_generator()
        yield d


def test_dry_run_and_play_agree_on_feasibility_across_a_grid_and_on_the_duration(default_daemon) -> None:
    d = default_daemon
    events = Events(d)
    verdicts: list[bool] = []
    walls: list[float] = []
    try:
        with Client(d.endpoint, timeout=10.0) as c:
            for goal in GRID:
                plan = c.dry_run("step", goal=goal, start=START)
                try:
                    reply = c.play("step", goal=goal, start=START)
                except Exception as e:  # refused: it must be the plan's own reason
                    assert not plan["feasible"] and plan["reason"] in str(e), (goal, plan["reason"], e)
                    verdicts.append(False)
                    continue
                asked = time.monotonic()
                assert plan["feasible"], (goal, plan["reason"])
                assert reply["expected_duration"] == plan["duration_s"]
                at, end = events.wait(run_id=reply["run_id"], finished=True)
                assert end["stopped"] is False and end["final_error"] < 0.002, (goal, end)
                ok, st = d.get("dmp/status")
                assert ok and st["fault"] is None, st["fault"]
                # on the wall clock of a shared machine (missed cycles delay a play): shown, not judged
                walls.append((at - asked) / plan["duration_s"] - 1.0)
                verdicts.append(True)
    finally:
        events.close()
    assert True in verdicts and False in verdicts, verdicts  # the grid holds both kinds
    print(
        f"\nplayed {verdicts.count(True)} of {len(GRID)} goals, refused {verdicts.count(False)}; wall-clock "
        f"duration against the plan's: {min(walls):+.1%} .. {max(walls):+.1%}"
    )


@pytest.mark.parametrize(
    "plan",
    [{}, {"tau": 0.8}, {"goal": [0.33, -0.20, 0.45]}, {"goal": [0.48, 0.20, 0.30], "tau": 2.5}],
    ids=["as-taught", "tau", "goal", "goal-and-tau"],
)
def test_the_plan_lasts_as_long_as_the_play_on_the_udp_simulator(plan) -> None:
    """The real loop playing over MXT UDP to the simulated controller, on a virtual clock (the host's load
    takes no part): its run lasts the plan's duration within 2 % (a cycle or two: that controller answers at
    once, the plan's at its boundary)."""
    motion = _line(START, [0.45, 0.10, 0.38], "step")
    with UdpRig() as rig:
        joints = rig.loop.robot.joints.tolist()
        report = dry_run(rig.config, {"motion": motion.to_dict(), "start": START, **plan}, joints)
        assert report["feasible"], report["reason"]
        rig.play(motion, start=START, **plan)
        n = rig.run_until(lambda: rig.ops("finished"), limit=round(3 * report["duration_s"] / DT))
        assert not rig.ops("finished")[0]["stopped"] and rig.loop.fault is None
    played = n * DT
    error = played / report["duration_s"] - 1.0
    print(f"\n{plan}: plan {report['duration_s']:.3f} s, played {played:.3f} s ({error:+.2%})")
    assert abs(error) <= 0.02
