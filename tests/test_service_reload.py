"""SIGHUP reloads the config: what can change while running does, what cannot is reported, a bad file
changes nothing, and dmpd (and the arm) keep running. The file is read off the loop, a regular file only,
within a timeout: a FIFO or a hung mount never holds the daemon."""

from __future__ import annotations

import asyncio
import json
import os
import queue
import signal
import threading
from typing import Any

import pytest
import yaml
from conftest import free_port
from daemon_helpers import running_daemon

from dmpd import lifecycle
from dmpd.config import ConfigError, load_config
from dmpd.lifecycle import read_config_file
from dmpd.service import Daemon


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


def test_a_reload_from_a_fifo_is_refused_at_once_and_the_daemon_answers_on(tmp_path) -> None:
    with running_daemon(tmp_path, free_port()) as d:
        d.wait_generator()
        events: queue.Queue[dict[str, Any]] = queue.Queue()
        sub = d.session.declare_subscriber(
            "dmp/events", lambda s: events.put(json.loads(s.payload.to_bytes()))
        )
        try:
            d.get("dmp/status")  # a round trip after the subscriber's declaration: the daemon knows of it
            d.config.unlink()
            os.mkfifo(d.config)  # no writer: reading it waits for one (before: the daemon's loop, for ever)
            d.proc.send_signal(signal.SIGHUP)
            while "reload" not in (e := events.get(timeout=30)).get("message", ""):
                pass
            assert e["level"] == "error" and "reload refused" in e["message"], e
            assert f"{d.config}: is a FIFO, not a regular file" in e["message"]
            ok, st = d.get("dmp/status")
            assert ok and st["generator"]["healthy"]
        finally:
            sub.undeclare()
        assert d.stop() == 0


def test_a_reload_reads_regular_files_only(tmp_path) -> None:
    good = tmp_path / "dmpd.yaml"
    good.write_text("teach: {K: 120.0}\n")
    assert read_config_file(good) == "teach: {K: 120.0}\n"
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    for path, kind in ((fifo, "a FIFO"), ("/dev/null", "a character device"), (tmp_path, "a directory")):
        with pytest.raises(ConfigError, match=f"is {kind}, not a regular file"):
            read_config_file(path)
    with pytest.raises(ConfigError, match="cannot read the config file"):
        read_config_file(tmp_path / "missing.yaml")


def test_a_read_that_hangs_is_refused_after_the_timeout_and_the_loop_runs_meanwhile(
    tmp_path, monkeypatch
) -> None:
    """A hung network mount cannot be made here: a read that blocks until released stands in for it."""
    path = tmp_path / "dmpd.yaml"
    path.write_text(yaml.safe_dump({"store": {"path": str(tmp_path / "motions")}}))
    daemon = Daemon(load_config(path), config_path=str(path))
    said: list[tuple[str, str]] = []
    daemon._event = lambda level, source, message, **extra: said.append((level, message))  # type: ignore[method-assign]
    release = threading.Event()

    def hung(p: object) -> str:
        release.wait(30)
        return path.read_text()

    monkeypatch.setattr(lifecycle, "read_config_file", hung)
    monkeypatch.setattr(lifecycle, "RELOAD_TIMEOUT", 0.5)

    async def scenario() -> tuple[Any, int]:
        ticks = 0

        async def ticker() -> None:
            nonlocal ticks
            while True:
                ticks += 1
                await asyncio.sleep(0.01)

        t = asyncio.ensure_future(ticker())
        result = await daemon.reload_config()
        t.cancel()
        return result, ticks

    try:
        result, ticks = asyncio.run(scenario())
    finally:
        release.set()
    assert result is None and ticks > 5  # refused; the loop ran other work while the read hung
    kept = "reload refused, the running configuration is kept"
    assert said == [("error", f"{kept}: {path}: not read within 0.5 s (a hung mount?)")]
