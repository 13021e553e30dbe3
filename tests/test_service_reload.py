"""SIGHUP reloads the config: what can change while running does, what cannot is reported, a bad file
changes nothing, and dmpd (and the arm) keep running."""

from __future__ import annotations

import json
import queue
import signal
from typing import Any

import yaml
from conftest import free_port
from daemon_helpers import running_daemon


def test_sighup_reloads_what_it_can_and_reports_the_rest(tmp_path) -> None:
    with running_daemon(tmp_path, free_port()) as d:
        d.wait_generator()
        events: queue.Queue[dict[str, Any]] = queue.Queue()
        sub = d.session.declare_subscriber(
            "dmp/events", lambda s: events.put(json.loads(s.payload.to_bytes()))
        )
        try:
            ok, before = d.get("dmp/status")
            data = yaml.safe_load(d.config.read_text())
            data["teach"] = {"K": 120.0, "keep_recordings": 3}
            data["limits"] = {"velocity": [0.1, 0.1, 0.1]}
            d.config.write_text(yaml.safe_dump(data))
            d.proc.send_signal(signal.SIGHUP)
            while "reloaded" not in (e := events.get(timeout=30)).get("message", ""):
                pass
            assert sorted(e["applied"]) == ["teach.K", "teach.keep_recordings"]
            assert e["restart_needed"] == ["limits.velocity"] and e["level"] == "warning"
            ok, after = d.get("dmp/status")
            assert ok and after["limits"] == before["limits"] and after["uptime"] > before["uptime"]
            assert after["generator"]["pid"] == before["generator"]["pid"]  # the generator was not touched

            d.config.write_text("teach: {K: -1}\n")
            d.proc.send_signal(signal.SIGHUP)
            while "reload refused" not in (e := events.get(timeout=30)).get("message", ""):
                pass
            assert "teach.K" in e["message"] and e["level"] == "error"
            assert d.get("dmp/status")[0] and d.proc.poll() is None
        finally:
            sub.undeclare()
        assert d.stop() == 0
