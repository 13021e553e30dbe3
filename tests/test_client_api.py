"""The Python client API for other programs, against a running dmpd: connect, list, play, stream goals
without waiting (a publisher), read the state, await the end of a run; and the shipped example runs."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from daemon_helpers import DaemonProcess, daemon_with_wave

from dmpctl.client import Client, DmpdError, GoalStream
from dmpd.bus.session import client_config

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "stream_goals.py"


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    tmp = tmp_path_factory.mktemp("client")
    with daemon_with_wave(tmp, duration=1.0) as d:
        yield d


def test_stream_goals_then_await_the_end_of_the_run(daemon) -> None:
    last = [0.42, 0.05, 0.36]
    with Client(daemon.endpoint) as c:
        assert [m["name"] for m in c.motions()] == ["wave"]
        run = c.play("wave", tau=3.0)
        with c.goal_stream() as goals:
            assert isinstance(goals, GoalStream)
            for k in range(200):
                goals.put([0.40, 0.0 + 0.0002 * k, 0.33])
            goals.put([0.9, 0.0, 0.3])  # outside the box: refused, comes back as an error, changes nothing
            refused = goals.errors.get(timeout=10)
            assert "outside the workspace" in refused["message"]
            goals.put(last)
            assert goals.sent == 202
        state = c.state()
        assert state["run_id"] == run["run_id"] and state["mode"] in ("APPROACH", "PLAYING", "SETTLING")
        end = c.wait_run(run["run_id"])
        assert end["run_id"] == run["run_id"] and not end["stopped"]
        assert end["final_error"] < 1e-3
        assert c.status()["x"] == pytest.approx(last, abs=1e-3)  # the last goal streamed is where it ended
        assert c.wait_run(run["run_id"])["finished"]  # a run already over: said at once


def test_connect_takes_a_zenoh_config_and_a_prefix(daemon) -> None:
    with Client(client_config((daemon.endpoint,)), prefix="dmp") as c:
        assert c.status()["mode"] == "IDLE"
    with pytest.raises(DmpdError, match="nothing declares other/alive"):
        Client(daemon.endpoint, prefix="other", timeout=1.0)
    assert isinstance(client_config((daemon.endpoint,)), zenoh.Config)


def test_the_shipped_example_runs(daemon) -> None:
    r = subprocess.run(
        [sys.executable, str(EXAMPLE), "wave", "--connect", daemon.endpoint, "--seconds", "1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "sent 100 goals (0 refused)" in r.stdout and "final error" in r.stdout
