"""End to end: dmpd as a subprocess with the in-process simulated controller, over real Zenoh. Teach from the
shipped recording, play, retarget with the PyPI zenoh-cli, tau and stop mid-motion, limits from the state
stream, a killed generator restarted, SIGTERM while playing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import free_port
from daemon_helpers import Bus, DaemonProcess, write_config

from dmpd.config import Config
from dmpd.vision import demo_recording

ZENOH_CLI = Path(sys.executable).parent / "zenoh"
LIMITS = Config().limits
WORKSPACE = Config().workspace


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    tmp = tmp_path_factory.mktemp("e2e")
    port = free_port()
    d = DaemonProcess(write_config(tmp, port), port)
    try:
        d.connect()
        ok, r = d.get("dmp/teach", {"name": "shipped", "source": str(demo_recording())}, timeout=60)
        assert ok, r
        d.wait_generator()
        yield d
    finally:
        d.stop()


@pytest.fixture
def bus(daemon: DaemonProcess) -> Iterator[Bus]:
    b = Bus(daemon)
    yield b
    b.close()


def play(daemon: DaemonProcess, bus: Bus, **req: Any) -> str:
    ok, r = daemon.get("dmp/play", {"motion": "shipped", **req})
    assert ok, r
    bus.state(run_id=r["run_id"], mode="PLAYING")
    return r["run_id"]


def assert_within_limits(states: list[dict[str, Any]]) -> None:
    v = np.array([s["v"] for s in states])
    # the simulator's home pose is above the box: an approach comes into it, a motion stays inside
    cmd = np.array([s["cmd"] for s in states if s["mode"] in ("PLAYING", "SETTLING")])
    assert np.all(np.abs(v) <= np.array(LIMITS.velocity) * (1 + 1e-9))
    assert np.all(cmd >= np.array(WORKSPACE.min) - 1e-9) and np.all(cmd <= np.array(WORKSPACE.max) + 1e-9)


def test_zenoh_cli_put_retargets_a_running_motion(daemon, bus) -> None:
    run_id = play(daemon, bus, tau=3.0)  # zenoh-cli takes about a second to start
    new_goal = [0.42, 0.05, 0.33]
    r = subprocess.run(
        [
            str(ZENOH_CLI),
            "--mode",
            "client",
            "--connect",
            daemon.endpoint,
            "put",
            "-k",
            "dmp/goal",
            "-v",
            json.dumps(new_goal),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    end = bus.event(run_id=run_id, finished=True)
    assert end["stopped"] is False
    states = [s for s in bus.log if s["run_id"] == run_id]
    assert states[-1]["goal"] == pytest.approx(new_goal)
    assert end["final_error"] < 0.002
    assert_within_limits(states)


def test_tau_put_mid_motion_rescales_the_run(daemon, bus) -> None:
    run_id = play(daemon, bus, tau=1.0)
    ok, st = daemon.get("dmp/status")
    assert ok and st["run_id"] == run_id and st["motion"] == "shipped"
    assert 0 < st["phase"] <= 1 and len(st["pose"]) == 6
    daemon.session.put("dmp/tau", b"1.5")
    assert bus.state(run_id=run_id, tau=1.5)["mode"] in ("PLAYING", "SETTLING")
    assert bus.event(run_id=run_id, finished=True)["stopped"] is False


def test_stop_mid_motion_stops_within_limits_and_holds(daemon, bus) -> None:
    run_id = play(daemon, bus, tau=4.0)
    ok, r = daemon.get("dmp/stop")
    assert ok and r["stopping"]
    assert bus.event(run_id=run_id, finished=True)["stopped"] is True
    hold = bus.state(mode="HOLD")
    assert hold["v"] == pytest.approx([0, 0, 0], abs=1e-9)
    assert_within_limits(bus.log)


def test_a_queued_play_blends_in_before_the_running_motion_ends(daemon, bus) -> None:
    first = play(daemon, bus, tau=2.0, goal=[0.35, 0.15, 0.30])
    ok, r = daemon.get("dmp/play", {"motion": "shipped", "goal": [0.45, -0.10, 0.35], "queue": True})
    assert ok, r
    second = r["run_id"]
    handed = bus.event(run_id=first, finished=True)
    assert handed["stopped"] is False and handed["final_error"] > 0.001  # taken over before the goal
    assert bus.event(run_id=second, finished=True)["final_error"] < 0.002
    runs = [s for s in bus.log if s["run_id"] in (first, second)]
    assert {s["run_id"] for s in runs if s["mode"] == "SETTLING"} <= {second}  # no stop at the first goal
    assert_within_limits(runs)
    ok, err = daemon.get("dmp/play", {"motion": "shipped", "queue": True, "start": [0.3, 0, 0.3]})
    assert not ok and "queued motion starts where the running one is" in err["error"]


def test_play_refusals_are_replies(daemon, bus) -> None:
    ok, err = daemon.get("dmp/play", {"motion": "nope"})
    assert not ok and "no motion named 'nope'" in err["error"]
    ok, err = daemon.get("dmp/play", {"motion": "shipped", "goal": [2, 0, 0]})
    assert not ok and "outside the workspace" in err["error"]
    ok, err = daemon.get("dmp/play", {"motion": "shipped", "tau": 0})
    assert not ok and "tau" in err["error"]


def generator_pid(daemon: DaemonProcess) -> int:
    """The generator's pid as the status reports it, checked to be a child of the daemon."""
    ok, st = daemon.get("dmp/status")
    pid = st["generator"]["pid"]
    assert ok and Path(f"/proc/{pid}/stat").read_text().split()[3] == str(daemon.proc.pid)
    return pid


def test_a_killed_generator_is_reported_and_restarted_holding(daemon, bus) -> None:
    run_id = play(daemon, bus, tau=4.0)
    os.kill(generator_pid(daemon), signal.SIGKILL)
    died = bus.event(source="generator", level="error")
    assert "died" in died["message"] and run_id in died["message"]
    bus.event(source="generator", message="generator running")
    bus.state(mode="IDLE")  # the new generator publishes (a safe state: nothing plays)
    ok, st = daemon.get("dmp/status")
    assert ok and st["generator"]["restarts"] >= 1 and st["mode"] in ("IDLE", "STARTING")
    run2 = play(daemon, bus, tau=1.0)
    assert bus.event(run_id=run2, finished=True)["stopped"] is False


def test_sigterm_while_playing_stops_the_arm_and_exits(tmp_path: Path) -> None:
    port = free_port()
    d = DaemonProcess(write_config(tmp_path, port), port)
    try:
        d.connect()
        ok, r = d.get("dmp/teach", {"name": "shipped", "source": str(demo_recording())}, timeout=60)
        assert ok, r
        d.wait_generator()
        b = Bus(d)
        play(d, b, tau=5.0)
        d.proc.send_signal(signal.SIGTERM)
        assert d.proc.wait(timeout=10) == 0
        log = d.output()
        assert "stopping" in log and "session ended" in log  # the generator sent END to the controller
        b.close()
    finally:
        d.stop()
