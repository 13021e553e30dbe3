"""A play refused before anything moved leaves a short run record: a plan that is not feasible (a path
through the wrist's singular band) and a second play while one runs are listed by ``dmpctl runs`` with
outcome ``refused`` and the reason, ``dmpctl runs show`` says the reason, and the file opens with the mcap
reader: the daemon's events on it (the refusal last), the request, the plan's summary with its first failing
pose, the motion attached. A request that is no play (a motion not in the library, a malformed document)
leaves none. Refused plays count in ``runs.keep``. A running dmpd (in-process simulated controller) over
real Zenoh on loopback."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import free_port
from daemon_helpers import Bus, DaemonProcess, ctl, motion, running_daemon

from dmpd.learn import Demonstration, learn
from dmpd.runs import Refusal, RunWriter, list_runs, read_run
from dmpd.store import MotionStore
from dmpd.testing.synthetic import minimum_jerk

ACROSS = ([0.30, -0.25, 0.20], [0.45, 0.25, 0.20])
"""A straight line at z 0.2 m through the band where the flange-down wrist is singular (J5 = 0)."""


def _across():
    t = np.linspace(0.0, 1.5, 50)
    s = minimum_jerk(t / 1.5)[:, None]
    a, b = np.asarray(ACROSS[0]), np.asarray(ACROSS[1])
    return learn(Demonstration(t, a + s * (b - a)), "across", n_bases=10)


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    tmp = tmp_path_factory.mktemp("run_refused")
    store = MotionStore(tmp / "motions")
    store.save(_across(), [])
    wave, demo = motion("wave")
    store.save(wave, [demo])
    with running_daemon(tmp, free_port()) as d:
        d.wait_generator()
        yield d


def _listed(d: DaemonProcess, capsys: Any) -> dict[str, dict[str, Any]]:
    code, out, _ = ctl(d, capsys, "--json", "runs")
    assert code == 0, out
    return {r["run_id"]: r for r in json.loads(out)["runs"]}


def _refused(d: DaemonProcess, capsys: Any, before: dict[str, Any], motion: str) -> dict[str, Any]:
    [new] = [r for i, r in _listed(d, capsys).items() if i not in before]
    assert new["outcome"] == "refused" and new["motion"] == motion and new["duration"] == 0.0
    code, out, _ = ctl(d, capsys, "runs", "show", new["run_id"])
    assert code == 0 and "refused" in out and new["reason"] in out, out
    code, _, err = ctl(d, capsys, "plot", "--run", new["run_id"])  # nothing moved: nothing to draw
    assert code == 1 and "refused before anything moved" in err, err
    return new


def test_a_play_whose_plan_is_not_feasible_leaves_a_refused_record(daemon, capsys) -> None:
    before = _listed(daemon, capsys)
    code, _, err = ctl(daemon, capsys, "play", "across", "--start", *map(str, ACROSS[0]))
    assert code == 1 and "not feasible" in err, err
    listed = _refused(daemon, capsys, before, "across")
    assert "not feasible" in listed["reason"] and "J5 at " in listed["reason"]
    run = read_run(listed["path"])
    assert run.complete and run.metadata["outcome"] == "refused"
    failure = run.records["plan"]["failure"]
    assert failure["what"] == "singularity" and len(failure["pose"]) == 3
    assert run.records["plan"]["feasible"] is False and run.records["plan"]["duration_s"] > 0
    assert run.records["request"]["start"] == ACROSS[0] and run.records["request"]["motion"] == "across"
    assert json.loads(run.attachments["motion.json"])["name"] == "across"
    [said] = run.messages["/events"]  # refused before it was handed to the generator: the refusal only
    assert said["process"] == "daemon" and said["level"] == "error" and said["run_id"] == listed["run_id"]
    assert said["message"] == listed["reason"] and said["failure"] == failure


def test_a_second_play_while_one_runs_leaves_a_refused_record_naming_the_run(daemon, capsys) -> None:
    bus = Bus(daemon)
    try:
        ok, first = daemon.get("dmp/play", {"motion": "wave", "tau": 4.0})
        assert ok, first
        bus.state(run_id=first["run_id"], mode="PLAYING")
        before = _listed(daemon, capsys)
        ok, err = daemon.get("dmp/play", {"motion": "wave", "by": "op-d"})
        assert not ok and first["run_id"] in err["error"]
        listed = _refused(daemon, capsys, before, "wave")
        assert listed["reason"] == err["error"] and listed["requested"]["by"] == "op-d"
        run = read_run(listed["path"])
        assert run.complete and json.loads(run.attachments["motion.json"])["name"] == "wave"
        evs = run.messages["/events"]  # handed to the generator, which refused it
        assert [e["process"] for e in evs] == ["daemon", "daemon"]
        assert "handed to the generator" in evs[0]["message"] and evs[-1]["message"] == err["error"]
        assert run.records["plan"]["feasible"] is True
        assert sorted(run.log_time["/events"]) == run.log_time["/events"]
    finally:
        daemon.get("dmp/stop")
        bus.close()


def test_a_request_that_is_no_play_leaves_no_record(daemon, capsys) -> None:
    before = _listed(daemon, capsys)
    ok, err = daemon.get("dmp/play", {"motion": "nosuch"})
    assert not ok and "no motion named" in err["error"]
    ok, err = daemon.get("dmp/play", b"{not json")
    assert not ok
    ok, plan = daemon.get("dmp/play", {"motion": "across", "start": ACROSS[0], "dry_run": True})
    assert ok and plan["feasible"] is False
    assert _listed(daemon, capsys).keys() == before.keys()


def test_refused_plays_count_in_the_runs_kept(tmp_path: Path) -> None:
    writer = RunWriter(tmp_path, keep=2, daemon_events=True)
    wave = motion("wave")[0].to_dict()
    for i in range(3):
        assert writer.refused(Refusal(f"r{i}", wave, {"motion": "wave"}, f"reason {i}"))
    assert [(r["run_id"], r["outcome"], r["reason"]) for r in list_runs(tmp_path)] == [
        ("r1", "refused", "reason 1"),
        ("r2", "refused", "reason 2"),
    ]
    assert json.loads(read_run(list_runs(tmp_path)[0]["path"]).attachments["motion.json"])["name"] == "wave"
