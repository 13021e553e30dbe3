"""Run records hold the daemon's own events: the play handed to the generator (who asked, the plan id, goal,
tau, the expected duration), the play confirmed, a stop asked, a replacement, and the run's end as the daemon
reports it, in the run's ``/events`` in order with the generator's (``process`` says which said it), on the
time line of the other channels. A running dmpd (in-process simulated controller) over real Zenoh on
loopback; each record read back with the mcap reader."""

from __future__ import annotations

import json
import queue
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from daemon_helpers import DaemonProcess, daemon_with_wave

from dmpd.runs import Run, find_run, read_run


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    with daemon_with_wave(tmp_path_factory.mktemp("run_daemon_events")) as d:
        yield d


@pytest.fixture
def events(daemon: DaemonProcess) -> Iterator[queue.Queue[dict[str, Any]]]:
    q: queue.Queue[dict[str, Any]] = queue.Queue()
    assert daemon.session is not None
    sub = daemon.session.declare_subscriber("dmp/events", lambda s: q.put(json.loads(s.payload.to_bytes())))
    yield q
    sub.undeclare()


def _wait(q: queue.Queue[dict[str, Any]], text: str = "", **match: Any) -> dict[str, Any]:
    while True:
        e = q.get(timeout=20)
        if all(e.get(k) == v for k, v in match.items()) and text in str(e.get("message")):
            return e


def _play(daemon: DaemonProcess, **req: Any) -> dict[str, Any]:
    ok, r = daemon.get("dmp/play", {"motion": "wave", **req})
    assert ok, r
    return r


def _record(daemon: DaemonProcess, q: queue.Queue[dict[str, Any]], run_id: str) -> Run:
    _wait(q, source="runs", run_id=run_id, recorded=True)
    root = Path(daemon.config).parent / "runs"
    return read_run(find_run(root, run_id)["path"])


def _index(evs: list[dict[str, Any]], process: str, text: str) -> int:
    return next(i for i, e in enumerate(evs) if e["process"] == process and text in e["message"])


def test_a_stopped_run_holds_the_daemons_events_in_order_with_the_generators(daemon, events) -> None:
    played = _play(daemon, tau=4.0, by="operator-a")
    run_id = played["run_id"]
    _wait(events, source="generator", run_id=run_id, text="-> PLAYING")
    ok, _ = daemon.get("dmp/stop")
    assert ok
    run = _record(daemon, events, run_id)
    assert run.complete and run.metadata["outcome"] == "stopped"
    evs = run.messages["/events"]
    assert {e["process"] for e in evs} == {"daemon", "generator"}
    handed = evs[_index(evs, "daemon", "handed to the generator")]
    assert handed["run_id"] == run_id and handed["by"] == "operator-a" and handed["tau"] == 4.0
    assert handed["expected_duration"] == played["expected_duration"] and "plan_id" in handed
    assert handed["goal"] == pytest.approx(played["goal"])
    order = [
        _index(evs, "daemon", "handed to the generator"),
        _index(evs, "generator", "mode "),  # the run begins
        _index(evs, "daemon", "playing wave"),  # the daemon's reply, once the generator confirmed it
        _index(evs, "daemon", "stop asked"),
    ]
    assert order == sorted(order), [evs[i]["message"] for i in order]
    assert order[-1] < min(
        _index(evs, "generator", "-> STOPPING"), _index(evs, "generator", "message finished")
    )
    # the daemon's report of the end is its last word, after the generator said the run ended (only the stop
    # ramp's coming to rest may follow it)
    end = [e for e in evs if e["process"] == "daemon"][-1]
    assert end["finished"] and end["stopped"] and end["run_id"] == run_id
    assert evs.index(end) > _index(evs, "generator", "message finished")
    assert all(
        e["process"] == "generator" for e in evs[evs.index(end) + 1 :]
    )  # (in the end's cycle, to rest)
    # one time line: the events' log times in order, the hand-over before the run's first cycle, the
    # daemon's report of the end after the cycle the generator said it in
    t = run.log_time["/events"]
    assert t == sorted(t)
    cycles = run.log_time["/cycle"]
    assert t[order[0]] < cycles[0] < t[order[2]]
    said = next(e for e in evs if e["process"] == "generator" and e.get("message_op") == "finished")
    at = run.log_time["/cycle"][[c["cycle"] for c in run.messages["/cycle"]].index(said["cycle"])]
    assert at <= t[-1]
    assert all(isinstance(e["time"], float) and isinstance(e["cycle"], int) for e in evs)
    # the log time is the Unix time an event was said (its "time", the bus's stamp), to the stamps' gap
    assert all(
        abs(at / 1e9 - e["time"]) < 0.02 for at, e in zip(t, evs, strict=True) if e["process"] == "daemon"
    )
    assert [e["cycle"] for e in evs] == sorted(e["cycle"] for e in evs)


def test_a_replaced_run_and_its_replacement_each_hold_the_daemons_words_on_it(daemon, events) -> None:
    first = _play(daemon, tau=4.0)
    _wait(events, source="generator", run_id=first["run_id"], text="-> PLAYING")
    second = _play(daemon, tau=1.0, replace=True, by="operator-b")
    assert second["replaced"] == first["run_id"]
    old = _record(daemon, events, first["run_id"])
    new = _record(daemon, events, second["run_id"])
    evs = old.messages["/events"]
    # the replacement's hand-over and confirmation were said while the replaced run's file was open
    asked = [e for e in evs if e["process"] == "daemon" and e.get("run_id") == second["run_id"]]
    assert [e["source"] for e in asked] == ["daemon", "play"]
    assert asked[0]["replace"] is True and asked[1]["replaced"] == first["run_id"]
    end = [e for e in evs if e["process"] == "daemon" and e.get("run_id") == first["run_id"]][-1]
    assert end["finished"]  # the daemon's last word on it: its end
    assert end["replaced_by"] == second["run_id"] and end["by"] == "operator-b"
    # the replacement's file begins with its own hand-over, said before its first cycle
    evs = new.messages["/events"]
    assert evs[0]["process"] == "daemon" and "handed to the generator" in evs[0]["message"], evs[:3]
    assert evs[0]["run_id"] == second["run_id"] and new.log_time["/events"][0] < new.log_time["/cycle"][0]
    assert new.metadata["outcome"] == "finished"
    assert [e for e in evs if e["process"] == "daemon"][-1]["finished"]
