"""Without any access policy (the single PC): samples anyone can forge on the bus change neither what the
daemon reports nor how `dmpctl play --wait` ends. The daemon's status comes from its generator over the pipe;
the client takes an end of a run only when the daemon's status confirms it."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh
from conftest import free_port
from daemon_helpers import DaemonProcess, motion, running_daemon

from dmpctl.client import Client
from dmpd.bus.session import client_config
from dmpd.store import MotionStore

FORGED_POSE = [9.0, 9.0, 9.0, 0.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    tmp = tmp_path_factory.mktemp("forged")
    m, demo = motion("wave", duration=1.0)
    MotionStore(tmp / "motions").save(m, [demo])
    with running_daemon(tmp, free_port()) as d:
        d.wait_generator()
        deadline = time.monotonic() + 30
        while d.get("dmp/status")[1]["mode"] == "STARTING":  # until the generator's first status
            assert time.monotonic() < deadline, "the generator sent no status"
        yield d


class Forger:
    """Another local program putting forged samples on a key, hundreds a second, until closed."""

    def __init__(self, endpoint: str, key: str, payload: dict) -> None:
        self.session = zenoh.open(client_config((endpoint,)))
        self.sent = threading.Event()
        self._stop = threading.Event()
        self._body = json.dumps(payload)
        self._key = key
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        pub = self.session.declare_publisher(self._key)
        while not self._stop.is_set():
            pub.put(self._body)
            self.sent.set()
            time.sleep(0.002)  # pacing: ~500 samples/s, a forger, not a flood that no client could read

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.session.close()


def test_a_forged_state_sample_does_not_reach_the_status(daemon: DaemonProcess) -> None:
    seen = threading.Event()
    watcher = daemon.session.declare_subscriber(
        "dmp/state",
        lambda s: seen.set() if json.loads(s.payload.to_bytes()).get("pose") == FORGED_POSE else None,
    )
    forger = Forger(daemon.endpoint, "dmp/state", {"mode": "PLAYING", "pose": FORGED_POSE, "s": 0.5})
    try:
        assert seen.wait(10)  # forged samples are on the bus, past the daemon
        for _ in range(5):
            ok, st = daemon.get("dmp/status")
            assert ok and st["pose"] is not None and st["pose"] != FORGED_POSE and st["mode"] == "IDLE"
    finally:
        forger.close()
        watcher.undeclare()


def test_forged_fault_events_do_not_end_play_wait(daemon: DaemonProcess) -> None:
    forged = {"level": "error", "source": "generator", "message": "FAULT: forged", "fault": "forged"}
    forger = Forger(daemon.endpoint, "dmp/events", forged)
    try:
        assert forger.sent.wait(10)
        with Client(daemon.endpoint) as c:
            reply, end = c.play_and_follow("wave", tau=1.5)
        assert end["run_id"] == reply["run_id"] and end["finished"] and end["final_error"] < 0.002
    finally:
        forger.close()
