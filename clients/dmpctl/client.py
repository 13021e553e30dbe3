"""A small Python client of the dmpd daemon over Zenoh (client mode), used by the ``dmpctl`` CLI.

```python
from dmpctl.client import Client

with Client("tcp/127.0.0.1:7447") as c:
    print(c.status()["mode"])
    run = c.play("wave", goal=[0.4, 0.1, 0.3])
    c.goal([0.42, 0.05, 0.3])  # retarget while it plays
    reply, end = c.play_and_follow("wave")  # play again and wait for the end
```

Gets return the daemon's JSON reply or raise :class:`DmpdError` with the daemon's message. Puts have no
reply: the daemon answers a rejected put with an error event, which :meth:`Client.put_checked` waits for a
moment. :class:`NoDaemon` (a DmpdError) means nothing answered at the endpoint.
"""

from __future__ import annotations

import contextlib
import json
import math
import queue
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import zenoh

from dmpd.bus import Keys, PayloadError
from dmpd.bus.payloads import check_motion_name
from dmpd.bus.session import DEFAULT_ENDPOINT, client_config

PUT_CHECK_SECONDS = 0.3
"""How long a checked put listens for the daemon's error event (the round trip on loopback is ~1 ms)."""


END_MODES = ("IDLE", "HOLD", "FAULT")
MAX_FOLLOW_SECONDS = 4 * 3600.0
"""Longest a client follows one run (tau is at most an hour)."""


class DmpdError(RuntimeError):
    """The daemon refused a request; the message is the daemon's, meant for a person."""


class NoDaemon(DmpdError):
    """Nothing answers at the endpoint (no dmpd running, wrong --connect, or a firewall)."""


class Client:
    """A client-mode Zenoh session to one daemon. Use as a context manager (the session must be closed)."""

    def __init__(self, connect: str = DEFAULT_ENDPOINT, prefix: str = "dmp", timeout: float = 5.0) -> None:
        self.endpoint = connect
        self.keys = Keys(prefix)
        self.timeout = timeout
        hint = "is dmpd running (`systemctl status dmpd`) and is --connect right?"
        try:
            self.session = zenoh.open(client_config((connect,)))
        except zenoh.ZError as e:
            first = str(e).split(" at ")[0]
            raise NoDaemon(f"no dmpd answers at {connect} ({first}); {hint}") from None
        except ValueError as e:  # a malformed endpoint
            raise NoDaemon(f"--connect {connect!r}: {e}") from None
        alive = list(self.session.liveliness().get(self.keys.alive, timeout=min(timeout, 2.0)))
        if not any(r.ok is not None for r in alive):
            self.session.close()
            raise NoDaemon(f"no dmpd answers at {connect} (nothing declares {self.keys.alive}); {hint}")

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if not self.session.is_closed():
            self.session.close()

    # -- primitives ----------------------------------------------------------------------------------------
    def get(self, key: str, payload: Any = None, timeout: float | None = None) -> Any:
        """One get; the daemon's JSON reply, or DmpdError with its message."""
        body = None if payload is None else json.dumps(payload)
        wait = self.timeout if timeout is None else timeout
        replies = list(self.session.get(key, payload=body, timeout=wait))
        if not replies:
            raise NoDaemon(f"{key}: no reply within {wait:g} s from {self.endpoint}")
        r = replies[0]
        if r.ok is not None:
            return json.loads(r.ok.payload.to_bytes())
        raise DmpdError(_error_text(r.err.payload.to_bytes()))

    def get_all(self, key: str, timeout: float | None = None) -> list[tuple[str, Any]]:
        """Every reply of a (wildcard) get as (key, JSON); an error reply raises DmpdError."""
        out = []
        for r in self.session.get(key, timeout=self.timeout if timeout is None else timeout):
            if r.ok is None:
                raise DmpdError(_error_text(r.err.payload.to_bytes()))
            out.append((str(r.ok.key_expr), json.loads(r.ok.payload.to_bytes())))
        return out

    @contextlib.contextmanager
    def events(self) -> Iterator[queue.Queue[dict[str, Any]]]:
        """Events of the daemon, as a queue, while the block runs."""
        q: queue.Queue[dict[str, Any]] = queue.Queue()
        sub = self.session.declare_subscriber(self.keys.events, lambda s: _enqueue(q, s))
        try:
            yield q
        finally:
            sub.undeclare()

    def subscribe(self, key: str, callback: Callable[[dict[str, Any]], None]) -> Any:
        """A subscriber calling ``callback`` with each JSON sample (undeclare it when done)."""

        def on_sample(s: zenoh.Sample) -> None:
            with contextlib.suppress(ValueError):
                callback(json.loads(s.payload.to_bytes()))

        return self.session.declare_subscriber(key, on_sample)

    def put_checked(
        self, key: str, value: Any, *, delete: bool = False, confirm: bool = False
    ) -> dict | None:
        """Put (or delete) ``key`` and listen briefly for the daemon's verdict.

        An error event naming the key raises DmpdError. With ``confirm`` an info event naming the key is
        awaited (the library confirms imports and removals) and returned; else None after the short check.
        """
        with self.events() as q:
            if delete:
                self.session.delete(key)
            else:
                self.session.put(key, json.dumps(value))
            deadline = time.monotonic() + (self.timeout if confirm else PUT_CHECK_SECONDS)
            while (left := deadline - time.monotonic()) > 0:
                try:
                    e = q.get(timeout=left)
                except queue.Empty:
                    break
                if e.get("key") != key and key not in str(e.get("message", "")):
                    continue
                if e.get("level") == "error":
                    raise DmpdError(str(e.get("message")))
                if confirm:
                    return e
        if confirm:
            raise DmpdError(f"{key}: the daemon did not confirm within {self.timeout:g} s")
        return None

    # -- the interface -------------------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        return self.get(self.keys.status)

    def motions(self) -> list[dict[str, Any]]:
        """Summaries of the library, sorted by name (broken files have ``ok: False`` and an error)."""
        return sorted((d for _, d in self.get_all(self.keys.motions)), key=lambda d: d["name"])

    def export(self, name: str) -> dict[str, Any]:
        """The export document of a motion (the motion and its demonstrations)."""
        return self.get(self.keys.motion(_name(name)))

    def import_(self, doc: dict[str, Any], name: str, overwrite: bool = False) -> dict[str, Any]:
        """Import an export document under ``name``; replacing a stored motion needs ``overwrite``."""
        body = {**doc, "overwrite": True} if overwrite else {k: v for k, v in doc.items() if k != "overwrite"}
        return self.put_checked(self.keys.motion(_name(name)), body, confirm=True) or {}

    def remove(self, name: str) -> dict[str, Any]:
        self.export(name)  # an unknown name fails here with the daemon's message
        return self.put_checked(self.keys.motion(name), None, delete=True, confirm=True) or {}

    def play(
        self,
        motion: str,
        goal: Sequence[float] | None = None,
        tau: float | None = None,
        start: str | Sequence[float] | None = None,
        queue: bool = False,
    ) -> dict[str, Any]:
        req: dict[str, Any] = {"motion": motion}
        if queue:
            req["queue"] = True
        if goal is not None:
            req["goal"] = list(goal)
        if tau is not None:
            req["tau"] = tau
        if start is not None:
            req["start"] = start if isinstance(start, str) else list(start)
        return self.get(self.keys.play, req)

    def teach(
        self,
        name: str,
        source: str | None = None,
        seconds: float | None = None,
        overwrite: bool = False,
        timeout: float = 600.0,
    ) -> dict[str, Any]:
        req: dict[str, Any] = {"name": name, "overwrite": overwrite}
        if source is not None:
            req["source"] = source
        if seconds is not None:
            req["seconds"] = seconds
        return self.get(self.keys.teach, req, timeout=timeout)

    def recognize(self, source: str | None = None, timeout: float = 600.0) -> dict[str, Any]:
        return self.get(self.keys.recognize, {} if source is None else {"source": source}, timeout=timeout)

    def play_and_follow(
        self,
        motion: str,
        on_state: Callable[[dict[str, Any]], None] | None = None,
        margin: float = 10.0,
        **play_args: Any,
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Play and wait until the run ends: (the play reply, the generator's last word on the run).

        The end is the ``finished`` event (with final_error) or a mode event of the run in IDLE, HOLD or
        FAULT; a fault or a dying generator raises DmpdError. ``on_state`` gets each state sample meanwhile
        (from a Zenoh thread). Subscribing before the play means no end can be missed."""
        sub = self.subscribe(self.keys.state, on_state) if on_state is not None else None
        try:
            with self.events() as q:
                reply = self.play(motion, **play_args)
                run_id = reply["run_id"]
                expected = reply.get("expected_duration")
                if not isinstance(expected, int | float) or not math.isfinite(expected) or expected < 0:
                    expected = 0.0
                # bounded: a queue wait beyond a few hours is an error (and beyond ~1e9 s one that raises)
                timeout = min(3.0 * expected + margin, MAX_FOLLOW_SECONDS)
                deadline = time.monotonic() + timeout
                while (left := deadline - time.monotonic()) > 0:
                    try:
                        e = q.get(timeout=left)
                    except queue.Empty:
                        break
                    if e.get("source") != "generator":
                        continue
                    if e.get("level") == "error" and (
                        "fault" in e or "died" in str(e.get("message")) or e.get("run_id") == run_id
                    ):
                        raise DmpdError(f"run {run_id}: {e.get('message')}")
                    if e.get("run_id") == run_id and (e.get("finished") or e.get("mode") in END_MODES):
                        return reply, e
                raise DmpdError(f"run {run_id}: not finished after {timeout:g} s")
        finally:
            if sub is not None:
                sub.undeclare()

    def stop(self) -> dict[str, Any]:
        return self.get(self.keys.stop)

    def ack(self) -> dict[str, Any]:
        return self.get(self.keys.ack)

    def goal(self, xyz: Sequence[float]) -> None:
        self.put_checked(self.keys.goal, [float(v) for v in xyz])

    def tau(self, seconds: float) -> None:
        self.put_checked(self.keys.tau, float(seconds))

    def obstacles(self, points: Sequence[Sequence[float]]) -> None:
        self.put_checked(self.keys.obstacles, [[float(v) for v in p] for p in points])


def _name(name: str) -> str:
    """A motion name checked here already: a path trick never becomes a key."""
    try:
        return check_motion_name("motion", name, "name")
    except PayloadError as e:
        raise DmpdError(str(e)) from None


def _error_text(raw: bytes) -> str:
    try:
        data = json.loads(raw)
    except ValueError:
        return raw.decode("utf-8", "replace")
    return str(data.get("error", data)) if isinstance(data, dict) else str(data)


def _enqueue(q: queue.Queue[dict[str, Any]], sample: zenoh.Sample) -> None:
    with contextlib.suppress(ValueError):
        data = json.loads(sample.payload.to_bytes())
        if isinstance(data, dict):
            q.put(data)
