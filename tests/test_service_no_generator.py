"""A cell with nothing attached: the controller does not answer (the generator cannot start) and the cameras
do not exist. dmpd keeps serving, says why on every request, keeps trying the controller and pings the
watchdog (it is healthy itself)."""

from __future__ import annotations

import json
import queue
import socket
from collections.abc import Iterator
from typing import Any

import pytest
from conftest import free_port
from daemon_helpers import DaemonProcess, write_config


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[DaemonProcess, socket.socket]]:
    tmp = tmp_path_factory.mktemp("nothing")
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp / "notify.sock"))
    port = free_port()
    cfg = write_config(
        tmp,
        port,
        robot={"backend": "melfa", "port": free_port(socket.SOCK_DGRAM)},  # nothing answers there
        camera={"source": "live", "left": str(tmp / "no-left-camera"), "right": str(tmp / "no-right")},
    )
    d = DaemonProcess(cfg, port, env={"NOTIFY_SOCKET": str(tmp / "notify.sock"), "WATCHDOG_USEC": "200000"})
    try:
        d.connect()
        yield d, notify
    finally:
        d.stop()
        notify.close()


def test_watchdog_pings_while_the_controller_is_off_and_status_says_so(cell) -> None:
    """dmpd is healthy although the controller is off: it keeps retrying; a restart would not help."""
    d, notify = cell
    seen = []
    while not any("WATCHDOG=1" in m for m in seen) or not any("(attempt 2)" in m for m in seen):
        seen.append(notify.recv(4096).decode())
    assert any("READY=1" in m for m in seen)
    assert any("STATUS=generator down, waiting for the controller at 127.0.0.1:" in m for m in seen)
    ok, st = d.get("dmp/status")
    assert ok and st["generator"]["failed_starts"] >= 2 and st["generator"]["next_start_in"] is not None
    assert "withheld" not in d.output()


def test_requests_are_refused_with_the_reason(cell) -> None:
    d, _ = cell
    events: queue.Queue[dict[str, Any]] = queue.Queue()
    sub = d.session.declare_subscriber("dmp/events", lambda s: events.put(json.loads(s.payload.to_bytes())))
    try:
        ok, st = d.get("dmp/status")
        assert ok and not st["generator"]["healthy"] and st["generator"]["pid"] is None
        for key, payload in (("dmp/play", {"motion": "x"}), ("dmp/stop", None), ("dmp/ack", None)):
            ok, err = d.get(key, payload)
            assert not ok and "the generator is not running" in err["error"], key
        d.session.put("dmp/goal", b"[0.4, 0.1, 0.3]")
        while (e := events.get(timeout=10)).get("key") != "dmp/goal":
            pass
        assert e["level"] == "error" and "not applied" in e["message"]
    finally:
        sub.undeclare()


def test_a_missing_camera_fails_the_teach_and_stores_nothing(cell) -> None:
    d, _ = cell
    ok, err = d.get("dmp/teach", {"name": "live1", "seconds": 1.0}, timeout=30)
    assert not ok
    assert err["error"].startswith("live cameras: camera ") and "cannot be opened" in err["error"]
    ok, st = d.get("dmp/status")
    assert ok and st["store"]["motions"] == 0 and st["teaching"] is None
    assert not (d.config.parent / "motions" / "live1.json").exists()
