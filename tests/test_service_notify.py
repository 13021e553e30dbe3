"""sd_notify: the protocol on a real AF_UNIX datagram socket, and what the daemon sends over its life."""

from __future__ import annotations

import os
import signal
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import free_port
from daemon_helpers import DaemonProcess, write_config

from dmpd.notify import Notifier


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    path = str(tmp_path / "notify.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(20)
    yield s, path
    s.close()


def messages(s: socket.socket) -> Iterator[dict[str, str]]:
    while True:
        data = s.recv(4096).decode()
        yield dict(line.split("=", 1) for line in data.split("\n"))


def test_a_service_manager_that_does_not_read_never_blocks_the_daemon(notify_socket) -> None:
    _, path = notify_socket  # bound, never read: its queue fills after a few datagrams
    n = Notifier({"NOTIFY_SOCKET": path})
    sent = [n.notify(WATCHDOG=1) for _ in range(1000)]
    assert sent[0] and not all(sent)  # the first went, later ones were dropped instead of waiting
    n.close()


def test_notifier_speaks_the_protocol(notify_socket) -> None:
    s, path = notify_socket
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "3000000"})
    assert n.enabled and n.watchdog_interval == 1.5
    assert n.notify(READY=1, STATUS="two\nlines")
    assert s.recv(4096) == b"READY=1\nSTATUS=two lines"
    n.close()


def test_no_socket_no_watchdog_means_no_op() -> None:
    n = Notifier({})
    assert not n.enabled and n.watchdog_interval is None and not n.notify(READY=1)
    assert (
        Notifier({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid() + 1)}).watchdog_interval is None
    )
    assert Notifier({"WATCHDOG_USEC": "0"}).watchdog_interval is None


def test_abstract_socket_address() -> None:
    name = f"dmpd-test-{os.getpid()}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(b"\0" + name.encode())
    s.settimeout(5)
    try:
        assert Notifier({"NOTIFY_SOCKET": "@" + name}).notify(WATCHDOG=1)
        assert s.recv(100) == b"WATCHDOG=1"
    finally:
        s.close()


def test_a_vanished_manager_does_not_raise(tmp_path: Path) -> None:
    assert Notifier({"NOTIFY_SOCKET": str(tmp_path / "gone.sock")}).notify(READY=1) is False


def test_the_daemon_notifies_ready_status_watchdog_and_stopping(tmp_path: Path, notify_socket) -> None:
    s, path = notify_socket
    port = free_port()
    d = DaemonProcess(
        write_config(tmp_path, port), port, env={"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "200000"}
    )
    try:
        seen: list[dict[str, str]] = []
        for m in messages(s):
            seen.append(m)
            if sum(x.get("WATCHDOG") == "1" for x in seen) == 3:
                break
        ready = next(i for i, m in enumerate(seen) if m.get("READY") == "1")
        assert any("STATUS" in m for m in seen[: ready + 1])
        assert all("WATCHDOG" not in m for m in seen[:ready])  # pings only once up and healthy
        d.connect()
        ok, st = d.get("dmp/status")
        assert ok and st["generator"]["healthy"]
        d.proc.send_signal(signal.SIGTERM)
        for m in messages(s):
            if "STOPPING" in m:
                assert m["STOPPING"] == "1"
                break
        assert d.proc.wait(timeout=10) == 0
    finally:
        d.stop()
