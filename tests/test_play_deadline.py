"""A play carries the client's deadline: one the client gave up on never starts later. The client sends when
it stops waiting (CLOCK_REALTIME), the daemon turns it into a CLOCK_MONOTONIC deadline in ``messages.Play``,
and the daemon and the generator both refuse a play past it."""

from __future__ import annotations

import json
import os
import queue
import signal
import time
from typing import Any

import pytest
from arm_helpers import arc_motion

from dmpd.bus import PayloadError
from dmpd.bus.payloads import parse_play
from dmpd.config import Config
from dmpd.generator import GeneratorLoop, Mode, VirtualClock, make_backend_for, messages

CFG = Config()


@pytest.fixture(scope="module")
def motion():
    return arc_motion()


def test_the_deadline_is_a_typed_field_of_play() -> None:
    play = messages.Play({"run_id": "r", "motion": {}}, deadline_ns=123)
    wire = play.to_wire()
    assert wire["deadline_ns"] == 123 and "deadline_ns" not in messages.from_wire(wire).plan
    assert messages.from_wire(wire) == play
    assert messages.from_wire({"op": "play", "run_id": "r"}).deadline_ns is None
    for bad in ("soon", 1.5, True):
        with pytest.raises(messages.UnknownMessage, match="deadline_ns"):
            messages.from_wire({"op": "play", "run_id": "r", "deadline_ns": bad})
    assert messages.Play({}, time.monotonic_ns() - 2_000_000_000).overdue() >= 2.0
    assert messages.Play({}, time.monotonic_ns() + 10**9).overdue() is None


def test_the_request_s_deadline_is_checked_like_any_field() -> None:
    ws = CFG.workspace
    assert parse_play("dmp/play", {"motion": "wave", "deadline": 1.7e9}, ws).deadline == 1.7e9
    assert parse_play("dmp/play", {"motion": "wave"}, ws).deadline is None
    for bad in ("soon", True, -5, float("inf")):
        with pytest.raises(PayloadError, match="deadline"):
            parse_play("dmp/play", {"motion": "wave", "deadline": bad}, ws)


def test_the_generator_refuses_a_play_past_its_deadline(motion) -> None:
    sent: list[dict[str, Any]] = []
    loop = GeneratorLoop(CFG, make_backend_for(CFG), None, VirtualClock(), on_message=sent.append)
    loop.open()
    plan = {"run_id": "late", "motion": motion.to_dict()}
    loop.handle(messages.Play(plan, time.monotonic_ns() - 1).to_wire())
    rejected = [m for m in sent if m["op"] == "rejected"]
    assert rejected and rejected[-1]["run_id"] == "late" and "deadline passed" in rejected[-1]["reason"]
    for _ in range(50):
        loop.cycle()
    assert loop.mode == Mode.IDLE and loop.plan is None  # and nothing started afterwards
    loop.handle(messages.Play({**plan, "run_id": "on time"}, time.monotonic_ns() + 10**10).to_wire())
    assert loop.mode in (Mode.APPROACH, Mode.PLAYING) and loop.plan.run_id == "on time"
    loop.close()


@pytest.mark.slow
def test_a_play_that_reaches_the_daemon_after_its_client_gave_up_never_starts(tmp_path) -> None:
    from daemon_helpers import daemon_with_wave

    from dmpctl.client import Client, DmpdError

    with daemon_with_wave(tmp_path) as d:
        assert d.session is not None
        ok, r = d.get("dmp/play", {"motion": "wave", "deadline": time.time() - 1.0})
        assert not ok and "deadline passed" in r["error"], r
        events: queue.Queue[dict[str, Any]] = queue.Queue()
        sub = d.session.declare_subscriber(
            "dmp/events", lambda s: events.put(json.loads(s.payload.to_bytes()))
        )
        with Client(d.endpoint, timeout=1.0) as client:
            plan = client.dry_run("wave")  # look first (then the play itself needs no planning)
            os.kill(d.proc.pid, signal.SIGSTOP)  # dmpd holds the request (a loop stuck on something)
            try:
                with pytest.raises(DmpdError, match=r"Timeout|no reply"):
                    client.play("wave", plan_id=plan["plan_id"])  # the client gives up: Timeout
            finally:
                os.kill(d.proc.pid, signal.SIGCONT)
            seen = []
            while "not played" not in (e := events.get(timeout=20)).get("message", ""):
                seen.append(e["message"])
            assert e["level"] == "error" and "deadline passed" in e["message"]
            ok, st = d.get("dmp/status")
            assert ok and st["mode"] == "IDLE" and st["run_id"] is None
            assert not [m for m in seen if "-> APPROACH" in m or "-> PLAYING" in m]  # it never started
        sub.undeclare()
