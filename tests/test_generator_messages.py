"""The daemon-generator pipe protocol: every message round-trips through a real pipe; others are refused."""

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
    m.Acked("a1", ok=True, mode="IDLE", cleared="alarm 1234"),
    m.Acked("a1", ok=False, mode="FAULT", reason="the controller still reports alarm 1234"),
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
