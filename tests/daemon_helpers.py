"""Helpers shared by the daemon's tests: a learned motion from a synthetic demonstration, and a running
dmpd subprocess with its own config, store and Zenoh port."""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import yaml
import zenoh

from dmpd.bus.session import client_config
from dmpd.learn import Demonstration, learn
from dmpd.motion import Motion
from dmpd.store import MotionStore
from dmpd.testing.synthetic import minimum_jerk


class Bus:
    """Queues of the daemon's events and state samples, as they come (``log``: every state sample)."""

    def __init__(self, d: DaemonProcess) -> None:
        self.events: queue.Queue[dict[str, Any]] = queue.Queue()
        self.states: queue.Queue[dict[str, Any]] = queue.Queue()
        s = d.session
        self._subs = [
            s.declare_subscriber("dmp/events", lambda x: self.events.put(json.loads(x.payload.to_bytes()))),
            s.declare_subscriber("dmp/state", self._on_state),
        ]
        self.log: list[dict[str, Any]] = []  # every state sample, in order
        d.get("dmp/status")

    def _on_state(self, sample: Any) -> None:
        st = json.loads(sample.payload.to_bytes())
        self.log.append(st)
        self.states.put(st)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()

    def event(self, **match: Any) -> dict[str, Any]:
        while True:
            e = self.events.get(timeout=20)
            if all(e.get(k) == v for k, v in match.items()):
                return e

    def state(self, **match: Any) -> dict[str, Any]:
        while True:
            s = self.states.get(timeout=20)
            if all(s.get(k) == v for k, v in match.items()):
                return s


def demonstration(
    start: tuple[float, float, float] = (0.30, -0.10, 0.30),
    duration: float = 2.0,
    n: int = 60,
    bend: float = 0.05,
) -> Demonstration:
    """A rest-to-rest minimum-jerk movement inside the default workspace, with a sideways bend."""
    t = np.linspace(0.0, duration, n)
    u = t / duration
    s = minimum_jerk(u)
    arc = np.sin(np.pi * u)
    x = np.stack([start[0] + 0.15 * s, start[1] + 0.2 * s + bend * arc, start[2] + bend * arc], axis=1)
    return Demonstration(t, x)


def motion(name: str = "wave", **kw: Any) -> tuple[Motion, Demonstration]:
    demo = demonstration(**kw)
    return learn(demo, name, n_bases=10), demo


def write_config(tmp: Path, port: int, **sections: dict[str, Any]) -> Path:
    """A daemon config in ``tmp`` listening on ``port`` with its library in ``tmp/motions``."""
    data: dict[str, Any] = {
        "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"]},
        "store": {"path": str(tmp / "motions")},
        "generator": {"priority": 0},
    }
    for k, v in sections.items():
        data.setdefault(k, {}).update(v)
    path = tmp / "dmpd.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


class DaemonProcess:
    """``python -m dmpd.service --config FILE`` as a subprocess, and a client session to it."""

    def __init__(
        self, config: Path, port: int, env: dict[str, str] | None = None, new_session: bool = False
    ) -> None:
        """``new_session``: dmpd leads a process group of its own (as a shell's job), for ``killpg``."""
        self.config = config
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "dmpd.service", "--config", str(config)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {})},
            text=True,
            start_new_session=new_session,
        )
        self.session: zenoh.Session | None = None
        # drain the output all the time: a full pipe would block the daemon's (and generator's) logging
        self.lines: queue.Queue[str] = queue.Queue()
        self._log: list[str] = []
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._log.append(line)
            self.lines.put(line)
        self.lines.put("")  # end of output

    def wait_for_line(self, fragment: str, timeout: float = 30.0) -> str:
        """The first output line containing ``fragment``; AssertionError if dmpd exits first."""
        while True:
            line = self.lines.get(timeout=timeout)
            assert line, f"dmpd exited before printing {fragment!r}"
            if fragment in line:
                return line

    def connect(self, timeout: float = 20.0) -> zenoh.Session:
        """Open a client session once the daemon's liveliness token is visible."""
        deadline = time.monotonic() + timeout
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"dmpd exited with {self.proc.returncode}:\n{self.output()}")
            try:
                s = zenoh.open(client_config((self.endpoint,)))
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)  # polling for a port to open: there is no event to wait on
                continue
            if list(s.liveliness().get("dmp/alive/*", timeout=2.0)):
                self.session = s
                return s
            s.close()
            if time.monotonic() > deadline:
                raise RuntimeError("dmpd did not declare dmp/alive/<zid>")

    def wait_generator(self, timeout: float = 30.0) -> None:
        """Return once the generator runs: its "generator running" event, or a status saying so."""
        assert self.session is not None
        q: queue.Queue[dict[str, Any]] = queue.Queue()
        sub = self.session.declare_subscriber("dmp/events", lambda s: q.put(json.loads(s.payload.to_bytes())))
        try:
            ok, st = self.get("dmp/status")
            if ok and st["generator"]["healthy"]:
                return
            while True:
                e = q.get(timeout=timeout)
                if e.get("message") == "generator running":
                    return
        finally:
            sub.undeclare()

    def get(self, key: str, payload: Any = None, timeout: float = 10.0) -> tuple[bool, Any]:
        """One get: (True, reply JSON) or (False, error JSON)."""
        assert self.session is not None
        body = (
            None
            if payload is None
            else (payload if isinstance(payload, bytes | str) else json.dumps(payload))
        )
        replies = list(self.session.get(key, payload=body, timeout=timeout))
        assert len(replies) == 1, f"{key}: expected one reply, got {len(replies)}"
        r = replies[0]
        if r.ok is not None:
            return True, json.loads(r.ok.payload.to_bytes())
        return False, json.loads(r.err.payload.to_bytes())

    def stop(self, timeout: float = 5.0) -> int:
        if self.session is not None:
            self.session.close()
            self.session = None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def output(self) -> str:
        """Everything printed so far (all of it once the process has exited and the pipe is drained)."""
        if self.proc.poll() is not None:
            while self.lines.get(timeout=10):
                pass
        return "".join(self._log)


@contextmanager
def running_daemon(tmp: Path, port: int, **sections: dict[str, Any]) -> Iterator[DaemonProcess]:
    d = DaemonProcess(write_config(tmp, port, **sections), port)
    try:
        d.connect()
        yield d
    finally:
        d.stop()


@contextmanager
def daemon_with_wave(tmp: Path, duration: float | None = None) -> Iterator[DaemonProcess]:
    """A running daemon on a free port whose library holds one motion, ``wave``, its generator running."""
    from conftest import free_port

    m, demo = motion("wave") if duration is None else motion("wave", duration=duration)
    MotionStore(tmp / "motions").save(m, [demo])
    with running_daemon(tmp, free_port()) as d:
        d.wait_generator()
        yield d


def ctl(daemon: DaemonProcess, capsys: Any, *args: str) -> tuple[int, str, str]:
    """Run ``dmpctl ARGS`` in-process against ``daemon``: (exit code, stdout, stderr)."""
    from dmpctl.cli import main

    code = main(["--connect", daemon.endpoint, *args])
    out = capsys.readouterr()
    return code, out.out, out.err
