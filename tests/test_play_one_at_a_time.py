"""One run at a time: a second play while one runs is refused (naming the run), unless --replace (a smooth
stop, then the new play) or --queue; the reply and the replaced run's end name it and who asked. Against a
running dmpd (in-process simulated controller) over real Zenoh on loopback."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from daemon_helpers import Bus, DaemonProcess, ctl, daemon_with_wave

from dmpctl.client import Client
from dmpd.config import Config

LIMITS = Config().limits


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    with daemon_with_wave(tmp_path_factory.mktemp("one_run")) as d:
        yield d


@pytest.fixture
def bus(daemon: DaemonProcess) -> Iterator[Bus]:
    b = Bus(daemon)
    yield b
    b.close()
    daemon.get("dmp/stop")  # the next test starts with nothing running
    b2 = Bus(daemon)
    try:
        ok, st = daemon.get("dmp/status")
        if ok and st["mode"] not in ("IDLE", "HOLD"):
            b2.state(mode="HOLD")
    finally:
        b2.close()


def _play(daemon: DaemonProcess, bus: Bus, **req: Any) -> dict[str, Any]:
    ok, r = daemon.get("dmp/play", {"motion": "wave", **req})
    assert ok, r
    return r


def test_a_second_play_is_refused_naming_the_running_run(daemon, bus, capsys) -> None:
    first = _play(daemon, bus, tau=4.0, by="operator-a")
    bus.state(run_id=first["run_id"], mode="PLAYING")
    ok, err = daemon.get("dmp/play", {"motion": "wave", "goal": [0.4, 0.0, 0.3], "by": "operator-b"})
    assert not ok
    assert first["run_id"] in err["error"] and "operator-a" in err["error"], err
    assert "--replace" in err["error"] and "--queue" in err["error"]
    code, out, _ = ctl(daemon, capsys, "--json", "play", "wave", "--tau", "2")  # the CLI: exit 1, JSON
    assert code == 1 and first["run_id"] in json.loads(out)["error"]["reason"]
    ok, st = daemon.get("dmp/status")
    assert ok and st["run_id"] == first["run_id"] and st["mode"] == "PLAYING"  # it plays on, untouched
    assert bus.event(run_id=first["run_id"], finished=True)["stopped"] is False


def test_replace_stops_the_running_run_smoothly_then_plays(daemon, bus) -> None:
    first = _play(daemon, bus, tau=4.0)
    bus.state(run_id=first["run_id"], mode="PLAYING")
    bus.state(run_id=first["run_id"], mode="PLAYING")  # moving, not just started
    with Client(daemon.endpoint) as c:
        second = c.play("wave", goal=[0.40, 0.0, 0.35], replace=True, by="operator-b")
    assert second["replaced"] == first["run_id"] and second["by"] == "operator-b"
    ended = bus.event(run_id=first["run_id"], finished=True)
    assert ended["stopped"] is True and ended["replaced_by"] == second["run_id"]
    assert ended["by"] == "operator-b" and "replaced by run " + second["run_id"] in ended["message"]
    said = bus.event(source="play", run_id=second["run_id"])
    assert said["replaced"] == first["run_id"] and "operator-b" in said["message"]
    done = bus.event(run_id=second["run_id"], finished=True)
    assert done["stopped"] is False and done["final_error"] < 0.002
    # between the two: a stop to rest (STOPPING), never a jump of the command; within the velocity limit
    modes = [(s["run_id"], s["mode"]) for s in bus.log]
    first_end = max(i for i, (r, _) in enumerate(modes) if r == first["run_id"])
    second_start = min(i for i, (r, _) in enumerate(modes) if r == second["run_id"])
    between = [m for _, m in modes[first_end + 1 : second_start]]
    assert "STOPPING" in between and "HOLD" not in between, between
    v = np.array([s["v"] for s in bus.log])
    assert np.all(np.abs(v) <= np.array(LIMITS.velocity) * (1 + 1e-9))
    cmd = np.array([s["cmd"] for s in bus.log])
    step = np.abs(np.diff(cmd, axis=0)).max(axis=1)
    assert step.max() < 0.05 * max(LIMITS.velocity)  # samples ~21 ms apart: no jump anywhere


def test_queue_plays_the_second_after_the_first(daemon, bus) -> None:
    first = _play(daemon, bus, tau=6.0, goal=[0.35, 0.15, 0.30])  # still playing after two plans
    bus.state(run_id=first["run_id"], mode="PLAYING")
    second = _play(daemon, bus, goal=[0.45, -0.10, 0.35], queue=True)
    assert second["queued_after"] == first["run_id"] and second["replaced"] is None
    ok, err = daemon.get("dmp/play", {"motion": "wave", "queue": True})
    assert not ok and f"run {second['run_id']}" in err["error"] and "already queued" in err["error"]
    handed = bus.event(run_id=first["run_id"], finished=True)
    assert handed["stopped"] is False and "replaced_by" not in handed
    assert bus.event(run_id=second["run_id"], finished=True)["final_error"] < 0.002


def test_a_play_at_rest_needs_neither(daemon, bus, tmp_path: Path) -> None:
    r = _play(daemon, bus, tau=1.0, replace=True)  # nothing to replace: it simply plays
    assert r["replaced"] is None
    assert bus.event(run_id=r["run_id"], finished=True)["stopped"] is False
