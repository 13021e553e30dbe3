"""The library keys of a running dmpd (subprocess, real Zenoh) under faults and hostile clients:

* finding 4: a failed import or delete (full disk, read-only disk) answers the client with the reason, at
  once, and the previous motion and its demonstrations are exactly as they were;
* finding 5: puts and deletes on a motion key are applied in the order they were sent;
* finding 7: a put that would replace a motion needs ``"overwrite": true`` in the payload;
* finding 9: a read-only library lets dmpd start and play, teach and import are refused with the reason;
  a teach source outside the recording roots is refused without telling whether the directory exists.

The daemon's disk is the faulty one of fs_faults.DiskFile (loaded by tests/faulty_disk/sitecustomize.py):
ENOSPC, EROFS are injected at the store's boundary with the operating system, as the kernel returns them.
"""

from __future__ import annotations

import json
import os
import queue
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from conftest import free_port
from daemon_helpers import DaemonProcess, motion, write_config
from fs_faults import DiskFile

from dmpctl.client import Client, DmpdError
from dmpd.store import MotionStore

TESTS = Path(__file__).parent


def _daemon(tmp: Path, disk: DiskFile, **sections: Any) -> DaemonProcess:
    port = free_port()
    path = os.pathsep.join([str(TESTS / "faulty_disk"), str(TESTS), os.environ.get("PYTHONPATH", "")])
    env = {"PYTHONPATH": path, "DMPD_TEST_DISK": str(disk.path)}
    d = DaemonProcess(write_config(tmp, port, **sections), port, env=env)
    d.connect()
    return d


@pytest.fixture
def wave(tmp_path: Path) -> dict[str, Any]:
    """A motion with its 60-sample demonstration stored before the daemon starts; its export document."""
    lib = MotionStore(tmp_path / "motions")
    m, demo = motion("wave")
    lib.save(m, [demo])
    return lib.export("wave")


@pytest.fixture
def disk(tmp_path: Path) -> DiskFile:
    d = DiskFile(tmp_path / "disk.json")
    d.set()
    return d


@pytest.fixture
def daemon(tmp_path: Path, wave, disk) -> Iterator[DaemonProcess]:
    d = _daemon(tmp_path, disk)
    try:
        yield d
    finally:
        d.stop()


def _client(d: DaemonProcess) -> Client:
    return Client(d.endpoint, timeout=10.0)


def test_an_import_on_a_full_disk_answers_with_the_reason_and_keeps_the_motion(daemon, disk, wave):
    other, demo = motion("wave", bend=0.01, n=200)
    doc = {"format": "dmpd-motion", "version": 1, "motion": other.to_dict()}
    doc["demonstrations"] = [{"t": demo.t.tolist(), "x": demo.x.tolist()}]
    disk.set(free=100)
    with _client(daemon) as c:
        with pytest.raises(DmpdError, match=r"No space left on device \(ENOSPC\)"):
            c.import_(doc, "wave", overwrite=True)
        assert c.export("wave") == wave  # the old parameters with their own 60 samples
        disk.set(refuse="EROFS")
        with pytest.raises(DmpdError, match=r"cannot remove motion 'wave'.*\(EROFS\)"):
            c.remove("wave")
        disk.set()
        assert c.export("wave") == wave
    assert "never retrieved" not in daemon.output()


def test_a_put_without_overwrite_does_not_replace_a_motion(daemon, wave):
    other = motion("wave", bend=0.01)[0]
    with _client(daemon) as c:
        with pytest.raises(DmpdError, match=r"exists.*overwrite"):
            c.put_checked(c.keys.motion("wave"), other.to_dict(), confirm=True)
        assert c.export("wave") == wave
        c.import_({"motion": other.to_dict()}, "wave", overwrite=True)
        assert c.export("wave")["motion"] == other.to_dict()


def test_puts_and_deletes_on_one_key_are_applied_in_the_order_sent(daemon, wave):
    doc = {"motion": wave["motion"], "overwrite": True}
    q: queue.Queue[dict[str, Any]] = queue.Queue()
    with _client(daemon) as c:
        sub = c.session.declare_subscriber(c.keys.events, lambda s: q.put(json.loads(s.payload.to_bytes())))
        c.status()  # a round trip: the daemon knows the subscription now
        # BLOCK, as Client.put_checked sends: the default (DROP) may drop a put or delete when the transmit
        # queue is full, which a loaded machine reached with these 100 in a burst (one event never came)
        block = zenoh.CongestionControl.BLOCK
        for i in range(50):
            key = c.keys.motion(f"o{i}")
            c.session.put(key, json.dumps(doc), congestion_control=block)
            c.session.delete(key, congestion_control=block)
        confirmed = 0
        while confirmed < 100:
            e = q.get(timeout=30)
            if e.get("source") == "store":
                assert e["level"] == "info", e
                confirmed += 1
        sub.undeclare()
        assert [e["name"] for e in c.motions()] == ["wave"]


def test_a_read_only_library_starts_lists_and_plays_but_refuses_teach_and_import(tmp_path, wave, disk):
    disk.set(refuse="EROFS")
    d = _daemon(tmp_path, disk)
    try:
        d.wait_generator()
        with _client(d) as c:
            assert [e["name"] for e in c.motions()] == ["wave"]
            assert c.export("wave") == wave
            assert c.play("wave")["motion"] == "wave"
            c.stop()
            with pytest.raises(DmpdError, match=r"read-only.*EROFS"):
                c.import_({"motion": wave["motion"]}, "copy")
            with pytest.raises(DmpdError, match=r"read-only.*EROFS"):
                c.teach("taught")
    finally:
        d.stop()


def test_a_teach_source_outside_the_recording_roots_tells_nothing_about_it(tmp_path, disk, wave):
    root = tmp_path / "recordings-here"
    root.mkdir()
    d = _daemon(tmp_path, disk, teach={"recording_roots": [str(root)]})
    try:
        answers = []
        for source in ("/etc", "/no/such/directory", str(tmp_path), "../../etc", "relative/dir"):
            ok, err = d.get("dmp/teach", {"name": "t1", "source": source})
            assert not ok
            answers.append(err["error"].replace(repr(source), "SOURCE"))
        assert len(set(answers)) == 1, answers  # the same words whether it exists or not
        assert "recording root" in answers[0]
        ok, err = d.get("dmp/teach", {"name": "t1", "source": str(root)})
        assert not ok and "frames.csv" in err["error"]  # inside a root: the usual help
    finally:
        d.stop()
