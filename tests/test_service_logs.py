"""Journald-friendly logs: syslog priority prefixes under systemd (JOURNAL_STREAM), context on state
changes, OpenCV's own warnings silenced."""

from __future__ import annotations

import json
import logging
import queue
import subprocess
import sys
from typing import Any

from conftest import free_port
from daemon_helpers import DaemonProcess, motion, write_config

from dmpd.logs import JournalFormatter
from dmpd.store import MotionStore


def test_journal_lines_carry_the_syslog_priority() -> None:
    f = JournalFormatter("%(name)s: %(message)s")

    def line(level: int, msg: str) -> str:
        return f.format(logging.LogRecord("dmpd", level, __file__, 1, msg, None, None))

    assert line(logging.ERROR, "x") == "<3>dmpd: x"
    assert line(logging.WARNING, "x") == "<4>dmpd: x"
    assert line(logging.INFO, "a\nb") == "<6>dmpd: a\n<6>b"


def test_the_daemon_under_the_journal_prefixes_priorities_and_gives_context(tmp_path) -> None:
    m, demo = motion("wave", duration=1.0)
    MotionStore(tmp_path / "motions").save(m, [demo])
    port = free_port()
    d = DaemonProcess(write_config(tmp_path, port), port, env={"JOURNAL_STREAM": "8:12345"})
    try:
        d.connect()
        d.wait_generator()
        events: queue.Queue[dict[str, Any]] = queue.Queue()
        sub = d.session.declare_subscriber(
            "dmp/events", lambda s: events.put(json.loads(s.payload.to_bytes()))
        )
        ok, r = d.get("dmp/play", {"motion": "wave", "goal": [0.4, 0.1, 0.3]})
        assert ok, r
        while "-> PLAYING" not in (e := events.get(timeout=30)).get("message", ""):
            pass
        assert e["context"] == {"run_id": r["run_id"], "motion": "wave", "goal": [0.4, 0.1, 0.3]}
        assert f"(motion wave, run {r['run_id']}, goal [0.4, 0.1, 0.3])" in e["message"]
        sub.undeclare()
        d.wait_for_line("-> PLAYING")
    finally:
        d.stop()
    lines = [ln for ln in d.output().splitlines() if ln.strip()]
    assert lines and all(ln[:3] in ("<3>", "<4>", "<6>", "<7>") for ln in lines), lines
    assert any(ln.startswith("<6>dmpd: dmpd 0.1.0 ready") for ln in lines)
    assert any(ln.startswith("<6>dmpd-generator: mode ") and "run " in ln for ln in lines)


def test_opencv_warnings_do_not_reach_the_log() -> None:
    code = "import dmpd.vision, cv2; cv2.VideoCapture(97)"  # no such camera: OpenCV would warn
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert "[ WARN" not in r.stderr and r.returncode == 0
