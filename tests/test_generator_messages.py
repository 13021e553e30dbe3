"""The daemon-generator pipe protocol: every message round-trips through a real pipe; others are refused (an
unknown op, a field missing or extra); a real generator loop sends only the protocol and refuses the rest."""

from __future__ import annotations

import multiprocessing
import pickle

import pytest

from dmpd.generator import messages as m

EXAMPLES: list[m.Message] = [
    m.Play({"run_id": "r1", "motion": {"name": "wave"}, "goal": [0.3, 0.0, 0.3], "tau": 2.0, "queue": False}),
    m.Stop(),
    m.Ack("a1"),
    m.Ack(None),
    m.Shutdown(),
    m.Ready([0.3, 0.0, 0.3, 180.0, 0.0, 180.0]),
    m.Status({"mode": "PLAYING", "run_id": "r1", "progress": 0.5, "arm": {"tcount": 3}}),
    m.Finished("r1", final_error=0.001, stopped=False),
    m.Finished("r1", final_error=None, stopped=True, fault="link lost"),
    m.Fault("robot: cannot open the session"),
    m.Rejected("r1", "goal outside the workspace box"),
    m.Finished("r1", final_error=0.01, stopped=True, replaced_by="r2", by="op@cell pid 7"),
    m.Accepted("r2", "after_stop", replaced="r1", goal=[0.4, 0.0, 0.3]),
    m.Accepted("r3", "queued", after="r2"),
    m.Acked("a1", ok=True, mode="IDLE", cleared="alarm 1234"),
    m.Acked("a1", ok=False, mode="FAULT", reason="the controller still reports alarm 1234"),
    m.UseArmModel({"version": 1, "filter_time": 0.01, "servo_time": 0.06}),
    m.ArmIdentified({"version": 1, "filter_time": 0.01, "servo_time": 0.06, "identified": True}, in_use=True),
]


def test_every_kind_has_an_example() -> None:
    assert {type(e) for e in EXAMPLES} == set(m.KINDS.values())


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda e: type(e).__name__)
def test_a_message_round_trips_through_the_pipe(message: m.Message) -> None:
    wire = message.to_wire()
    assert wire["op"] == message.op
    assert m.from_wire(pickle.loads(pickle.dumps(wire))) == message
    parent, child = multiprocessing.Pipe()
    with parent, child:
        parent.send(wire)
        assert m.from_wire(child.recv()) == message


def test_the_wire_dicts_are_what_the_generator_always_sent() -> None:
    assert m.Acked("a1", ok=True, mode="IDLE", cleared=None).to_wire() == {
        "op": "acked",
        "id": "a1",
        "ok": True,
        "mode": "IDLE",
        "cleared": None,
    }
    assert "fault" not in m.Finished("r1").to_wire()
    assert m.Status({"mode": "IDLE"}).to_wire() == {"op": "status", "mode": "IDLE"}


@pytest.mark.parametrize(
    "wire",
    [{"op": "nonsense"}, {}, {"op": None}, "play", ["op", "stop"], {"op": "ack", "id": "a", "extra": 1}],
)
def test_an_unknown_message_is_refused_naming_it(wire: object) -> None:
    with pytest.raises(m.UnknownMessage):
        m.from_wire(wire)


@pytest.mark.parametrize(
    "wire",
    [
        {"op": "ack"},
        {"op": "ready"},
        {"op": "finished", "final_error": 0.0, "stopped": False},
        {"op": "fault"},
        {"op": "rejected", "run_id": "r1"},
        {"op": "acked", "id": "a1", "mode": "IDLE", "cleared": None},
        {"op": "finished", "run_id": "r1", "x": 1},
    ],
    ids=[
        "ack-no-id",
        "ready-no-pose",
        "finished-no-run",
        "fault-no-reason",
        "rejected-no-reason",
        "acked-no-ok",
        "extra",
    ],
)
def test_a_message_missing_a_field_it_needs_is_refused_naming_it(wire: dict) -> None:
    with pytest.raises(m.UnknownMessage, match=str(wire["op"])):
        m.from_wire(wire)


def _loop(messages: list[dict]):
    from dmpd.config import Config
    from dmpd.generator import GeneratorLoop, VirtualClock, make_backend_for

    config = Config()
    loop = GeneratorLoop(config, make_backend_for(config), None, VirtualClock(), on_message=messages.append)
    loop.open()
    return loop


def test_what_the_generator_sends_is_the_protocol_and_what_it_is_sent_is_understood() -> None:
    """A real loop (in-process simulator, virtual clock), driven through ``handle`` with wire dicts as the
    daemon sends them: every message it sends back decodes to its typed message and round-trips."""
    from arm_helpers import START, arc_motion

    sent: list[dict] = []
    loop = _loop(sent)
    motion = arc_motion().to_dict()
    loop.handle(m.Play({"run_id": "r1", "motion": motion, "start": START}).to_wire())
    loop.handle(m.Play({"run_id": "r2", "motion": {"name": "broken"}}).to_wire())  # refused
    for _ in range(200):
        loop.cycle()
    loop.handle(m.Stop().to_wire())
    for _ in range(2000):
        loop.cycle()
        if loop.mode.value in ("HOLD", "IDLE") and any(w["op"] == "finished" for w in sent):
            break
    loop.handle(m.Ack("a1").to_wire())
    for _ in range(50):
        loop.cycle()
    typed = [m.from_wire(w) for w in sent]
    assert [t.to_wire() for t in typed] == sent
    kinds = {type(t) for t in typed}
    assert {m.Ready, m.Status, m.Rejected, m.Finished, m.Acked} <= kinds, kinds
    (finished,) = [t for t in typed if isinstance(t, m.Finished)]
    assert finished.run_id == "r1" and finished.stopped
    assert [t.run_id for t in typed if isinstance(t, m.Rejected)] == ["r2"]
    assert [t.id for t in typed if isinstance(t, m.Acked)] == ["a1"]


def test_the_generator_ignores_a_message_outside_the_protocol_and_says_so(caplog) -> None:
    sent: list[dict] = []
    loop = _loop(sent)
    before = loop.mode
    with caplog.at_level("WARNING", logger="dmpd"):
        loop.handle({"op": "launch", "run_id": "x"})
        loop.handle({"op": "ack", "id": "a", "x": 1})  # a field it does not know
    assert loop.mode == before and not [w for w in sent if w["op"] in ("acked", "rejected", "finished")]
    assert sum("plan: unknown message" in r.getMessage() for r in caplog.records) == 2


def test_the_generator_cannot_send_a_message_outside_the_protocol() -> None:
    sent: list[dict] = []
    loop = _loop(sent)
    n = len(sent)
    with pytest.raises(m.UnknownMessage):
        loop._emit({"op": "finished", "final_error": 0.0})  # no run_id
    assert len(sent) == n
