"""A controller that does not answer: the generator cannot start, dmpd keeps serving the library and says
why playing fails, on gets and on puts."""

from __future__ import annotations

import json
import queue
import socket
from pathlib import Path

from conftest import free_port
from daemon_helpers import running_daemon


def test_without_a_generator_requests_are_refused_with_the_reason(tmp_path: Path) -> None:
    robot = {"backend": "melfa", "port": free_port(socket.SOCK_DGRAM)}  # nothing answers there
    with running_daemon(tmp_path, free_port(), robot=robot) as d:
        events: queue.Queue[dict] = queue.Queue()
        sub = d.session.declare_subscriber(
            "dmp/events", lambda s: events.put(json.loads(s.payload.to_bytes()))
        )
        ok, st = d.get("dmp/status")
        assert ok and not st["generator"]["healthy"] and st["generator"]["pid"] is None
        ok, err = d.get("dmp/play", {"motion": "x"})
        assert not ok and "the generator is not running" in err["error"]
        for key in ("dmp/stop", "dmp/ack"):
            ok, err = d.get(key)
            assert not ok and "the generator is not running" in err["error"]
        d.session.put("dmp/goal", b"[0.4, 0.1, 0.3]")
        while (e := events.get(timeout=10)).get("key") != "dmp/goal":
            pass
        assert e["level"] == "error" and "not applied" in e["message"]
        ok, listing = d.get("dmp/status")
        assert ok and listing["store"]["motions"] == 0  # the library still answers
        sub.undeclare()
