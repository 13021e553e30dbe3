"""A cell on loopback for the tests: a Zenoh router process (``python -m dmpd.bus.router`` with the shipped
config/cell/router*.json5), simulated MELFA controllers over UDP (``dmpd-melfa-sim``) and dmpd daemons built
from the shipped config/cell/arm*.yaml, with only addresses, ports and file paths changed."""

from __future__ import annotations

import json
import queue
import re
import secrets
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml
import zenoh
from conftest import free_port
from daemon_helpers import DaemonProcess, motion

from dmpctl.client import Client
from dmpd.bus.session import Credentials
from dmpd.store import MotionStore

ROOT = Path(__file__).resolve().parents[1]
CELL = ROOT / "config" / "cell"
ARMS = ("arm1", "arm2")
PEOPLE = ("operator", "monitor", "intruder")  # intruder: a valid login that no policy names
WAIT = 30.0


def prefix(arm: str) -> str:
    return f"cell1/{arm}/dmp"


class Router:
    """``python -m dmpd.bus.router --config FILE`` on a loopback port; restartable on the same port."""

    def __init__(self, config: Path, listen: str, overrides: dict[str, Any]) -> None:
        self.args = [sys.executable, "-m", "dmpd.bus.router", "--config", str(config), "--listen", listen]
        for key, value in overrides.items():
            self.args += ["--set", f"{key}={json.dumps(value)}"]
        self.endpoint = listen
        self.proc: subprocess.Popen[str] | None = None
        self.start()

    def start(self) -> None:
        self.proc = subprocess.Popen(self.args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        line = self.proc.stdout.readline()  # type: ignore[union-attr]
        assert line.startswith("router ready"), line + self.proc.communicate(timeout=10)[0]
        # keep draining: a full pipe would block the router's logging
        threading_drain(self.proc)

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


def threading_drain(proc: subprocess.Popen[str]) -> None:
    import threading

    def drain() -> None:
        for _ in proc.stdout:  # type: ignore[union-attr]
            pass

    threading.Thread(target=drain, daemon=True).start()


class Sim:
    """``dmpd-melfa-sim`` on an ephemeral UDP port. No communication timeout: the machine running the tests
    is busy, and these tests are about the bus, not the controller's timing."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "dmpd.robot.simserver", "--port", "0", "--timeout-cycles", "-1"],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        line = self.proc.stdout.readline()  # type: ignore[union-attr]
        match = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
        assert match, line
        self.port = int(match.group(1))

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(10)


def arm_config(tmp: Path, arm: str, router: str, users_file: Path, sim_port: int, **zenoh_keys: Any) -> Path:
    """The shipped config/cell/<arm>.yaml with this machine's addresses, ports and files."""
    data = yaml.safe_load((CELL / f"{arm}.yaml").read_text())
    port = free_port()
    data["zenoh"].update(listen=[f"tcp/127.0.0.1:{port}"], connect=[router], users_file=str(users_file))
    data["zenoh"].update(zenoh_keys)
    data["robot"].update(host="127.0.0.1", port=sim_port, lost_after=0.5)
    data["store"] = {"path": str(tmp / arm / "motions")}
    data["generator"] = {"priority": 0}
    path = tmp / f"{arm}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def store_motion(tmp: Path, arm: str) -> None:
    m, demo = motion("wave")
    MotionStore(tmp / arm / "motions").save(m, [demo])


def start_daemon(config: Path) -> DaemonProcess:
    d = DaemonProcess(config, 0)
    d.wait_for_line("ready on", timeout=60)
    return d


def write_users(tmp: Path) -> dict[str, str]:
    """Fresh random passwords: the router's users file and each arm's own (one line) users file."""
    passwords = {name: secrets.token_urlsafe(16) for name in (*ARMS, *PEOPLE)}
    (tmp / "users.txt").write_text("".join(f"{n}:{p}\n" for n, p in passwords.items()))
    for arm in ARMS:
        (tmp / f"{arm}-users.txt").write_text(f"{arm}:{passwords[arm]}\n")
    for name, p in passwords.items():
        (tmp / f"{name}.password").write_text(p + "\n")
    return passwords


def wait_client(make: Callable[[], Client], timeout: float = WAIT) -> Client:
    """A Client once its daemon answers (connecting retries: the router or the daemon may be coming up)."""
    from dmpctl.client import NoDaemon

    deadline = time.monotonic() + timeout
    while True:
        try:
            return make()
        except NoDaemon:
            if time.monotonic() > deadline:
                raise


class Feed:
    """A queue of one key's JSON samples (state or events) on a client's session."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.q: queue.Queue[dict[str, Any]] = queue.Queue()
        self.log: list[dict[str, Any]] = []
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        data = json.loads(sample.payload.to_bytes())
        self.log.append(data)
        self.q.put(data)

    def wait(self, pred: Callable[[dict[str, Any]], bool], timeout: float = WAIT) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            assert left > 0, f"no sample matched within {timeout} s; last: {self.log[-1:]}"
            try:
                item = self.q.get(timeout=left)
            except queue.Empty:
                continue
            if pred(item):
                return item

    def close(self) -> None:
        self.sub.undeclare()


def credentials(tmp: Path, name: str) -> Credentials:
    return Credentials(user=name, password=(tmp / f"{name}.password").read_text().strip())


def copy_config(name: str, tmp: Path) -> Path:
    return Path(shutil.copy(CELL / name, tmp / name))
