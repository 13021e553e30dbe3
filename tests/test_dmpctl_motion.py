"""dmpctl's motion commands against a daemon with the simulated arm: play --wait, goal, tau, stop, ack,
obstacles, watch; exit codes and --json outputs."""

from __future__ import annotations

import json
import queue
import signal
import subprocess
import sys
from collections.abc import Iterator

import pytest
from daemon_helpers import DaemonProcess, ctl, daemon_with_wave


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    tmp = tmp_path_factory.mktemp("dmpctl_motion")
    with daemon_with_wave(tmp, duration=1.0) as d:
        yield d


def test_play_wait_reports_the_end_of_the_run(daemon, capsys) -> None:
    code, out, _ = ctl(daemon, capsys, "--json", "play", "wave", "--wait", "--goal", "0.42", "0.1", "0.3")
    assert code == 0
    r = json.loads(out)
    assert r["end"]["run_id"] == r["play"]["run_id"] and r["end"]["finished"] and not r["end"]["stopped"]
    assert r["end"]["final_error"] < 0.002
    code, out, _ = ctl(daemon, capsys, "play", "wave", "--wait", "--tau", "0.5")
    assert code == 0 and "done, final error" in out


def test_play_without_wait_returns_the_run(daemon, capsys) -> None:
    code, out, _ = ctl(daemon, capsys, "--json", "play", "wave", "--start", "current")
    assert code == 0 and json.loads(out)["start"] == "current"
    code, out, _ = ctl(daemon, capsys, "--json", "stop")
    assert code == 0 and json.loads(out)["stopping"] is True


def test_refusals_exit_1_with_the_reason(daemon, capsys) -> None:
    code, _, err = ctl(daemon, capsys, "play", "nope")
    assert code == 1 and "no motion named 'nope'" in err
    code, _, err = ctl(daemon, capsys, "play", "wave", "--goal", "2", "0", "0")
    assert code == 1 and "outside the workspace" in err
    code, _, err = ctl(daemon, capsys, "goal", "0.4", "0.1", "0.9")
    assert code == 1 and "dmp/goal" in err and "outside the workspace" in err
    code, _, err = ctl(daemon, capsys, "tau", "99999")
    assert code == 1 and "dmp/tau" in err
    code, _, err = ctl(daemon, capsys, "obstacles", "500,0,0")
    assert code == 1 and "obstacles" in err


def test_accepted_puts_exit_0(daemon, capsys) -> None:
    code, out, _ = ctl(daemon, capsys, "--json", "goal", "0.4", "0.1", "0.3")
    assert code == 0 and json.loads(out) == {"goal": [0.4, 0.1, 0.3]}
    assert ctl(daemon, capsys, "tau", "2")[0] == 1  # nothing plays: refused (see test_dmpctl_truthful)
    code, out, _ = ctl(daemon, capsys, "--json", "obstacles", "0.35,0,0.3", "0.4,0.1,0.3")
    assert code == 0 and len(json.loads(out)["obstacles"]) == 2
    code, out, _ = ctl(daemon, capsys, "obstacles")
    assert code == 0 and "cleared" in out


def test_ack_without_a_fault(daemon, capsys) -> None:
    code, out, _ = ctl(daemon, capsys, "--json", "ack")
    reply = json.loads(out)  # the outcome: nothing to clear, and the mode it leaves
    assert code == 0 and reply == {"acknowledged": True, "fault": None, "mode": reply["mode"]}
    assert reply["mode"] in ("IDLE", "HOLD")


def test_watch_prints_state_lines(daemon, capsys) -> None:
    code, out, _ = ctl(daemon, capsys, "--json", "watch", "--count", "3", "--rate", "100")
    assert code == 0
    lines = [json.loads(line) for line in out.splitlines()]
    assert len(lines) == 3 and all("mode" in s and len(s["x"]) == 3 for s in lines)
    code, out, _ = ctl(daemon, capsys, "watch", "--count", "2", "--rate", "100")
    assert code == 0 and len(out.splitlines()) == 2


def test_ctrl_c_during_play_wait_stops_the_arm(daemon) -> None:
    q: queue.Queue[dict] = queue.Queue()
    sub = daemon.session.declare_subscriber("dmp/events", lambda s: q.put(json.loads(s.payload.to_bytes())))
    daemon.get("dmp/status")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dmpctl.cli",
            "--connect",
            daemon.endpoint,
            "play",
            "wave",
            "--tau",
            "20",
            "--wait",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        while "PLAYING" not in (e := q.get(timeout=20)).get("message", ""):
            pass
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 130
        assert "stopped, the arm holds" in proc.stderr.read()
        while not (e := q.get(timeout=20)).get("finished"):
            pass
        assert e["stopped"] is True
    finally:
        proc.kill()
        proc.wait()
        sub.undeclare()
