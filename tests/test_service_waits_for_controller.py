"""dmpd started before the controller (the README's order): it stays up, retries, says so in its events,
and plays once the controller answers."""

from __future__ import annotations

import json
import queue
import socket
import subprocess
import sys
from typing import Any

from conftest import free_port
from daemon_helpers import motion, running_daemon

from dmpd.store import MotionStore


def test_the_generator_starts_once_the_controller_answers(tmp_path) -> None:
    m, demo = motion("wave", duration=1.0)
    MotionStore(tmp_path / "motions").save(m, [demo])
    udp = free_port(socket.SOCK_DGRAM)
    with running_daemon(tmp_path, free_port(), robot={"backend": "melfa", "port": udp}) as d:
        events: queue.Queue[dict[str, Any]] = queue.Queue()
        sub = d.session.declare_subscriber(
            "dmp/events", lambda s: events.put(json.loads(s.payload.to_bytes()))
        )
        sim = None
        try:
            while "failed_starts" not in (e := events.get(timeout=60)):
                pass
            assert e["source"] == "generator" and f"127.0.0.1:{udp}" in e["message"]
            assert "trying again in" in e["message"] and e["retry_in"] > 0
            sim = subprocess.Popen(
                [sys.executable, "-m", "dmpd.robot.simserver", "--port", str(udp)],
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            assert "listening" in sim.stdout.readline()
            while events.get(timeout=60).get("message") != "generator running":
                pass
            ok, st = d.get("dmp/status")
            assert ok and st["generator"]["healthy"] and st["generator"]["failed_starts"] == 0
            ok, r = d.get("dmp/play", {"motion": "wave"})
            assert ok, r
        finally:
            sub.undeclare()
            if sim is not None:
                sim.terminate()
                sim.wait(10)
