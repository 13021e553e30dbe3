"""The Python client of the dmpd daemon over Zenoh (client mode): the API for other programs, and what the
``dmpctl`` CLI is built on.

```python
from dmpctl.client import Client

with Client("tcp/127.0.0.1:7447") as c:
    print(c.status()["mode"], [m["name"] for m in c.motions()])
    run = c.play("wave", goal=[0.4, 0.1, 0.3])
    with c.goal_stream() as goals:  # a declared publisher: put and go on, no waiting
        for k in range(300):
            goals.put([0.40, 0.10 + 0.0003 * k, 0.30])  # e.g. at 100 Hz from a camera loop
            ...
    end = c.wait_run(run["run_id"])  # the generator's last word on the run (final_error, stopped)
    print(c.state()["x"])  # the newest telemetry sample

# a cell: one session to the router, one Client view per arm (docs/cell.md)
cred = Credentials(user="operator", password=read_password_file("/etc/dmpd/operator.password"))
with Client("tcp/192.168.10.1:7447", prefix="cell1/arm1/dmp", credentials=cred) as arm1:
    arm2 = arm1.arm("cell1/arm2/dmp")
    arm1.play("wave"); arm2.play("wave")
```

Gets return the daemon's JSON reply or raise :class:`DmpdError` with the daemon's message. Puts have no
reply: the daemon answers a rejected put with an error event. :meth:`Client.goal` (one retarget from a
person) listens for that event a moment (``PUT_CHECK_SECONDS``); a program streaming goals uses
:meth:`Client.goal_stream`, which does not wait, and follows ``errors`` (the rejections, as they come).
:class:`NoDaemon` (a DmpdError) means nothing answered at the endpoint.

One daemon is trusted per prefix: the one whose liveliness token ``<prefix>/alive/<zid>`` names its Zenoh
id. A reply to a get is taken only from that id (Zenoh's replier id); a reply from another process on the
same key (on an unauthenticated bus any local process can answer ``dmp/status``) is an error naming both,
and so are two tokens on one prefix. A reply that is not what the daemon sends (a field missing, not JSON)
is a :class:`DmpdError` saying so, never a traceback.

A runnable example: ``examples/stream_goals.py``.
"""

from __future__ import annotations

import contextlib
import getpass
import json
import math
import os
import queue
import re
import socket
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import zenoh

from dmpd.bus import Keys, PayloadError
from dmpd.bus.payloads import check_motion_name
from dmpd.bus.session import DEFAULT_ENDPOINT, Credentials, client_config

PUT_CHECK_SECONDS = 0.3
"""How long a checked put listens for the daemon's error event (the round trip on loopback is ~1 ms)."""
GOAL_CONFIRM_SECONDS = 1.0
"""How long :meth:`Client.goal` waits for the daemon's status to show the goal it put."""


DRY_RUN_WAIT = 60.0
"""Seconds :meth:`Client.dry_run` waits at least for the plan (computed 2-8x faster than real time)."""

END_MODES = ("IDLE", "HOLD", "FAULT")
MAX_FOLLOW_SECONDS = 4 * 3600.0
"""Longest a client follows one run (tau is at most an hour)."""


class DmpdError(RuntimeError):
    """The daemon refused a request; the message is the daemon's, meant for a person.

    ``key`` is the bus key (or ``connect``, ``file``, ...) the refusal is about and ``reason`` the message
    without that key, so that a program (or ``dmpctl --json``) can tell them apart."""

    def __init__(self, message: str, key: str | None = None) -> None:
        super().__init__(message)
        if key is None and ": " in message and "/" in message.split(": ", 1)[0]:
            key = message.split(": ", 1)[0]  # the daemon's messages start with the key they are about
        self.key = key
        self.reason = message[len(key) + 2 :] if key and message.startswith(f"{key}: ") else message


class NoDaemon(DmpdError):
    """Nothing answers at the endpoint (no dmpd running, wrong --connect, or a firewall)."""


def _hint(credentials: Credentials | None) -> str:
    hint = "is dmpd running (`systemctl status dmpd`) and is --connect right?"
    if credentials is not None:
        hint += " Are the credentials (user, password, certificate) right?"
    return hint


def open_session(
    connect: str | zenoh.Config = DEFAULT_ENDPOINT,
    credentials: Credentials | None = None,
    config_file: str | None = None,
) -> zenoh.Session:
    """A client-mode session to ``connect`` (an endpoint, or a complete ``zenoh.Config``); NoDaemon when
    nothing lets it connect."""
    endpoint = connect if isinstance(connect, str) else "the configured endpoints"
    try:
        conf = client_config((connect,), config_file, credentials) if isinstance(connect, str) else connect
        return zenoh.open(conf)
    except zenoh.ZError as e:
        first = str(e).split(" at ")[0]
        raise NoDaemon(f"no dmpd answers at {endpoint} ({first}); {_hint(credentials)}", "connect") from None
    except ValueError as e:  # a malformed endpoint
        raise NoDaemon(f"--connect {connect!r}: {e}", "connect") from None


def alive_tokens(session: zenoh.Session, prefix: str, timeout: float = 2.0) -> dict[str, set[str]]:
    """Who declares each arm under ``prefix`` (a key expression: ``cell1/*/dmp`` matches every arm of cell
    1): {arm prefix: the Zenoh ids its ``<prefix>/alive/<zid>`` tokens name}, one id per arm unless another
    process claims it too."""
    found: dict[str, set[str]] = {}
    for r in session.liveliness().get(f"{prefix}/alive/*", timeout=timeout):
        if r.ok is None:
            continue
        arm, _, zid = str(r.ok.key_expr).rpartition("/alive/")
        found.setdefault(arm, set()).add(zid)
    return dict(sorted(found.items()))


def claimed_twice(arm: str, zids: set[str]) -> DmpdError:
    return DmpdError(
        f"{arm}/alive: {len(zids)} processes declare this arm: {', '.join(sorted(zids))}; only one is its "
        "daemon (on a bus without authentication any local process can declare it), so none is trusted",
        f"{arm}/alive",
    )


def alive_daemons(session: zenoh.Session, prefix: str, timeout: float = 2.0) -> dict[str, str]:
    """The daemons that are up under ``prefix``, as {arm prefix: Zenoh id} (see :func:`alive_tokens`). Two
    ids on one arm are a DmpdError naming both (two processes claim one arm: which one to believe?)."""
    found = alive_tokens(session, prefix, timeout)
    for arm, zids in found.items():
        if len(zids) > 1:
            raise claimed_twice(arm, zids)
    return {arm: next(iter(zids)) for arm, zids in found.items()}


def requester(session: zenoh.Session | None = None) -> str:
    """Who asks, as a play names its requester: ``user@host pid N`` (and the Zenoh id of ``session``). Not
    authenticated: in a cell the router's access control says who may play at all (docs/cell.md)."""
    try:
        user = getpass.getuser()
    except (KeyError, OSError):  # no name for this uid (a container)
        user = f"uid{os.getuid()}"
    who = f"{user}@{socket.gethostname()} pid {os.getpid()}"
    if session is not None:
        with contextlib.suppress(Exception):
            who += f" zid {str(session.info.zid())[:8]}"
    return who[:120]


def _replier(r: zenoh.Reply) -> str | None:
    rid = r.replier_id
    return None if rid is None else str(rid.zid)


class Client:
    """A client-mode Zenoh session to one daemon. Use as a context manager (the session must be closed)."""

    def __init__(
        self,
        connect: str | zenoh.Config = DEFAULT_ENDPOINT,
        prefix: str = "dmp",
        timeout: float = 5.0,
        credentials: Credentials | None = None,
        config_file: str | None = None,
        session: zenoh.Session | None = None,
    ) -> None:
        """``connect``: the daemon's endpoint (client mode) or the cell's router, or a complete
        ``zenoh.Config`` (TLS, user and password, routers: whatever the deployment needs). ``prefix``: the
        daemon's ``zenoh.prefix``. ``credentials``: what the router (or a daemon with a users file) asks for;
        ``session``: share an open session (see :meth:`arm`)."""
        self.endpoint = connect if isinstance(connect, str) else "the configured endpoints"
        self.keys = Keys(prefix)
        self.timeout = timeout
        self._owns_session = session is None
        self.session = session if session is not None else open_session(connect, credentials, config_file)
        try:
            daemons = alive_daemons(self.session, prefix, min(timeout, 2.0))
        except DmpdError:
            self.close()
            raise
        if prefix not in daemons:
            self.close()
            raise NoDaemon(
                f"no dmpd answers at {self.endpoint} (nothing declares {self.keys.alive_named}); "
                f"{_hint(credentials)}",
                "connect",
            )
        self.daemon_zid = daemons[prefix]
        """The Zenoh id of the daemon this client trusts (its ``alive/<zid>`` token)."""

    def arm(self, prefix: str) -> Client:
        """Another daemon (another arm's ``zenoh.prefix``) over this client's session; NoDaemon if none
        answers. Closing this client closes the session of both."""
        return Client(self.endpoint, prefix, self.timeout, session=self.session)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._owns_session and not self.session.is_closed():
            self.session.close()

    # -- primitives ----------------------------------------------------------------------------------------
    def get(self, key: str, payload: Any = None, timeout: float | None = None) -> Any:
        """One get; the daemon's JSON reply, or DmpdError with its message. Only the trusted daemon's reply
        counts (see the module's docstring); a get that ends without one before ``timeout`` was refused or
        not answered (an access policy, most likely), and says so at once."""
        wait = self.timeout if timeout is None else timeout
        replies = self._replies(key, payload, wait)
        r = replies[0]
        if r.ok is not None:
            return _decode(key, r.ok.payload.to_bytes())
        raise DmpdError(_error_text(r.err.payload.to_bytes()), key)

    def get_all(self, key: str, timeout: float | None = None) -> list[tuple[str, Any]]:
        """Every reply of a (wildcard) get as (key, JSON); an error reply raises DmpdError."""
        out = []
        for r in self._replies(key, None, self.timeout if timeout is None else timeout, empty_ok=True):
            if r.ok is None:
                raise DmpdError(_error_text(r.err.payload.to_bytes()))
            out.append((str(r.ok.key_expr), _decode(key, r.ok.payload.to_bytes())))
        return out

    def _replies(self, key: str, payload: Any, wait: float, empty_ok: bool = False) -> list[zenoh.Reply]:
        """The daemon's replies to a get of ``key``; DmpdError if another process replied too, or none
        came."""
        body = None if payload is None else json.dumps(payload)
        started = time.monotonic()
        replies = list(
            self.session.get(
                key,
                payload=body,
                timeout=wait,
                target=zenoh.QueryTarget.ALL,  # every replier, so that a second one cannot hide
                consolidation=zenoh.ConsolidationMode.NONE,
            )
        )
        # an error reply with no replier is Zenoh's own (the get's timeout), not another process's answer
        replies = [r for r in replies if r.ok is not None or _replier(r) is not None]
        foreign = sorted({str(z) for r in replies if (z := _replier(r)) != self.daemon_zid})
        if foreign and len(foreign) == len(replies) == 1:
            raise DmpdError(
                f"{key}: the reply came from {foreign[0]}, not from the daemon "
                f"{self.keys.alive_token(self.daemon_zid)} names (did dmpd restart? connect again); on a bus "
                "without authentication any local process can answer, so it is not trusted",
                key,
            )
        if foreign:
            raise DmpdError(
                f"{key}: replies from two processes: {self.daemon_zid} (the daemon "
                f"{self.keys.alive_token(self.daemon_zid)} names) and {', '.join(foreign)}; another "
                "process answers on this key (on a bus without authentication any local process can), so no "
                "reply is trusted",
                key,
            )
        if not replies and not empty_ok:
            took = time.monotonic() - started
            if took < 0.9 * wait:
                raise NoDaemon(
                    f"{key}: refused or not answered: the get ended after {took:.2f} s without a reply from "
                    f"the daemon (an access policy that does not let you make this request?)",
                    key,
                )
            raise NoDaemon(f"{key}: no reply within {wait:g} s from {self.endpoint}", key)
        return replies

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
                # BLOCK: a large document (an import of long demonstrations) is sent whole, never dropped
                # when the transmit queue is full (the default drops it, and the daemon never hears of it)
                self.session.put(key, json.dumps(value), congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + (self.timeout if confirm else PUT_CHECK_SECONDS)
            while (left := deadline - time.monotonic()) > 0:
                try:
                    e = q.get(timeout=left)
                except queue.Empty:
                    break
                if e.get("key") != key and key not in str(e.get("message", "")):
                    continue
                if e.get("level") == "error":
                    raise DmpdError(str(e.get("message")), key)
                if confirm:
                    return e
        if confirm:
            raise DmpdError(f"{key}: the daemon did not confirm within {self.timeout:g} s")
        return None

    # -- the interface -------------------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        st = expect(self.keys.status, self.get(self.keys.status), STATUS_FIELDS)
        expect(f"{self.keys.status}: generator", st["generator"], {"restarts": int})
        return st

    def cameras(self) -> dict[str, Any]:
        """The camera devices on the daemon's machine and the configured ones (with hints)."""
        return self.get(self.keys.cameras)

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

    # -- run records ----------------------------------------------------------------------------------------
    def runs(self) -> dict[str, Any]:
        """The run records the daemon keeps, oldest first: ``{"runs": [{run_id, motion, start, duration,
        outcome, file, path, bytes, ...}], "path", "keep", "recording", "writing"}``."""
        return self.get(self.keys.runs)

    def run(self, run_id: str) -> dict[str, Any]:
        """One run record's summary (its id or a prefix of it that names one): the listing's fields, and
        ``complete`` (readable to its summary) and ``messages`` (counts per topic)."""
        return self.get(self.keys.run(_run_id(run_id)))

    def run_file(self, run_id: str) -> bytes:
        """One run record's MCAP file (read it with :func:`dmpd.runs.read_run` or the ``mcap`` package)."""
        key = self.keys.run_file(_run_id(run_id))
        r = self._replies(key, None, max(self.timeout, 30.0))[0]
        if r.ok is None:
            raise DmpdError(_error_text(r.err.payload.to_bytes()), key)
        return r.ok.payload.to_bytes()

    def remove_run(self, run_id: str) -> dict[str, Any]:
        """Remove one run record; the daemon's confirmation event (an error event raises DmpdError)."""
        found = self.run(run_id)  # an unknown id fails here with the daemon's message
        return self.put_checked(self.keys.run(found["run_id"]), None, delete=True, confirm=True) or {}

    def play(
        self,
        motion: str,
        goal: Sequence[float] | None = None,
        tau: float | None = None,
        start: str | Sequence[float] | None = None,
        queue: bool = False,
        replace: bool = False,
        by: str | None = None,
        plan_id: str | None = None,
    ) -> dict[str, Any]:
        """Play ``motion``. While another run plays the daemon refuses it (naming that run) unless ``queue``
        (start before the running one ends, taking over its position and velocity) or ``replace`` (stop the
        running one smoothly, then play this one). ``by`` names the requester in the refusal, the reply and
        the replaced run's end (default: :func:`requester`). The reply names the run it ``replaced`` or is
        ``queued_after``. The play is planned first (:meth:`dry_run`) and refused by the daemon if that plan
        is not feasible, with its reason; a plan made while the arm moves (``queue``, ``replace``) is made
        again with the play. ``plan_id``: the plan of an earlier :meth:`dry_run` with the same arguments
        (look, then move: no second planning; the daemon plans again if the arm moved since)."""
        # plan first (a dry run may take seconds: it waits longer than a play), then play that plan: the
        # daemon reuses it if the arm has not moved since, so the play's own deadline covers no planning
        req: dict[str, Any] = {"motion": motion, "by": by if by is not None else requester(self.session)}
        if plan_id is None and not (queue or replace):  # (from a moving arm, planned again with the play)
            plan_id = self.dry_run(motion, goal=goal, tau=tau, start=start).get("plan_id")
        if plan_id:
            req["plan_id"] = plan_id
        if queue:
            req["queue"] = True
        if replace:
            req["replace"] = True
        req.update(_what_to_play(goal, tau, start))
        # when this client stops waiting (the get's own timeout): a play that reaches the daemon later,
        # e.g. one that was stopped meanwhile, is refused there instead of moving the arm unannounced
        req["deadline"] = time.time() + self.timeout
        return expect(self.keys.play, self.get(self.keys.play, req, timeout=self.timeout), PLAY_FIELDS)

    def dry_run(
        self,
        motion: str,
        goal: Sequence[float] | None = None,
        tau: float | None = None,
        start: str | Sequence[float] | None = None,
        trajectory: bool = False,
    ) -> dict[str, Any]:
        """The plan a play would be, from where the arm is (or ``start``), with ``goal`` and ``tau``:
        computed by the daemon with the generator's own play code (temporal coupling, the landing, the
        limiter) against the arm's kinematics (joint ranges and speeds, reach, the singularity margin, the
        workspace box). Nothing moves. The reply: ``feasible``, ``duration_s``, ``reason`` (the first
        failure: pose, joint, margin), ``time_scale`` (its lowest value and where), ``slowed``,
        ``cartesian`` (v/a/j peaks and limits per axis), ``joints`` (peaks, ranges, |J5|); with
        ``trajectory`` its samples too (t, x, time_scale, joints_deg, mode)."""
        req: dict[str, Any] = {"motion": motion, "dry_run": True, **_what_to_play(goal, tau, start)}
        if trajectory:
            req["trajectory"] = True
        # nothing moves, so waiting longer than for a play is harmless: a long motion takes seconds to plan
        wait = max(self.timeout, DRY_RUN_WAIT)
        return expect(self.keys.play, self.get(self.keys.play, req, timeout=wait), DRY_RUN_FIELDS)

    def teach(
        self,
        name: str,
        source: str | Sequence[str] | None = None,
        seconds: float | None = None,
        overwrite: bool = False,
        timeout: float = 600.0,
        *,
        sample: Sequence[int] | None = None,
        colour: str | None = None,
        accept: bool = False,
    ) -> dict[str, Any]:
        """Teach ``name``. ``sample`` (x, y, w, h) inside the ball in the first left frame, or ``colour``,
        for this teach only; ``accept`` stores a fit that misses its tolerance (else it is refused)."""
        req: dict[str, Any] = {"name": name, "overwrite": overwrite}
        if source is not None:
            req["source"] = source if isinstance(source, str) else list(source)
        if seconds is not None:
            req["seconds"] = seconds
        if sample is not None:
            req["sample"] = [int(v) for v in sample]
        if colour is not None:
            req["colour"] = colour
        if accept:
            req["accept"] = True
        return self.get(self.keys.teach, req, timeout=timeout)

    def recognize(self, source: str | None = None, timeout: float = 600.0) -> dict[str, Any]:
        return self.get(self.keys.recognize, {} if source is None else {"source": source}, timeout=timeout)

    def identify_arm(self, step: float | None = None, timeout: float = 120.0) -> dict[str, Any]:
        """A small move near the arm's pose (each axis ``step`` m, default 3 mm, out and back), then the arm
        model its replies fit, in use and kept by the daemon; DmpdError saying why not."""
        return self.get(self.keys.arm_identify, {} if step is None else {"step": step}, timeout=timeout)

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
        (from a Zenoh thread). Subscribing before the play means no end can be missed.

        An event is a sample anyone allowed to publish on ``events`` can forge (in a cell the router's policy
        lets only the daemon; on an open bus anyone): so an end is taken only once the daemon's status (a
        get, answered by the daemon from its generator) says the run is no longer running."""
        sub = self.subscribe(self.keys.state, on_state) if on_state is not None else None
        try:
            with self.events() as q:
                reply = self.play(motion, **play_args)
                expected = reply.get("expected_duration")
                if not isinstance(expected, int | float) or not math.isfinite(expected) or expected < 0:
                    expected = 0.0
                # bounded: a queue wait beyond a few hours is an error (and beyond ~1e9 s one that raises)
                timeout = min(3.0 * expected + margin, MAX_FOLLOW_SECONDS)
                return reply, self._await_end(q, reply["run_id"], timeout)
        finally:
            if sub is not None:
                sub.undeclare()

    def _run_over(self, run_id: str) -> dict[str, Any] | None:
        """The daemon's status if it says the run ``run_id`` is over (its own word, from its generator)."""
        try:
            st = self.status()
        except DmpdError:
            return None
        return st if st.get("run_id") != run_id or st.get("mode") in END_MODES else None

    def stop(self) -> dict[str, Any]:
        return expect(self.keys.stop, self.get(self.keys.stop), {})

    def ack(self) -> dict[str, Any]:
        return expect(self.keys.ack, self.get(self.keys.ack), {})

    def wait_run(self, run_id: str, timeout: float = 600.0) -> dict[str, Any]:
        """Wait until run ``run_id`` ends: the generator's ``finished`` event (final_error, stopped). A fault
        or a dying generator raises DmpdError. A run that already ended before this call is seen through the
        status (not playing it any more); its final word is then not known: ``{"run_id", "finished": True}``.
        """
        with self.events() as q:
            if self.status().get("run_id") != run_id:
                return {"run_id": run_id, "finished": True, "final_error": None}
            return self._await_end(q, run_id, timeout)

    def _await_end(self, q: queue.Queue[dict[str, Any]], run_id: str, timeout: float) -> dict[str, Any]:
        """The run's end from the events ``q`` carries, confirmed by the daemon's status.

        An event is a sample anyone allowed to publish on ``events`` can forge (in a cell the router's policy
        lets only the daemon; on an open bus anyone): so an end is taken only once the daemon's status (a
        get, answered by the daemon from its generator) says the run is no longer running."""
        deadline = time.monotonic() + timeout
        restarts = self.status()["generator"]["restarts"]
        ended: dict[str, Any] | None = None  # the run's end, as an event announced it
        failed: dict[str, Any] | None = None  # an error event that would end it
        next_check = 0.0
        while (left := deadline - time.monotonic()) > 0:
            claimed = ended or failed
            try:
                e = q.get(timeout=min(left, 0.25) if claimed is not None else left)
            except queue.Empty:
                e = None
            if e is not None and e.get("source") == "generator" and _ends_run(e, run_id):
                if e.get("level") == "error":
                    failed = e
                else:
                    ended = e
            if (ended or failed) is None or time.monotonic() < next_check:
                continue
            next_check = time.monotonic() + 0.25  # a flood of events is not a flood of gets
            if (st := self._run_over(run_id)) is None:
                continue
            if st.get("mode") == "FAULT":
                raise DmpdError(f"run {run_id}: FAULT: {st.get('fault')}", self.keys.play)
            if st["generator"]["restarts"] != restarts:
                raise DmpdError(
                    f"run {run_id}: the generator died ({st['generator']['error']})", self.keys.play
                )
            if ended is not None:
                return ended
            # an error event, but the daemon reports no fault: wait for the run's own end
        raise DmpdError(f"run {run_id}: not finished after {timeout:g} s", self.keys.play)

    def state(self, timeout: float | None = None) -> dict[str, Any]:
        """The next telemetry sample (``<prefix>/state``, 50 Hz while the generator runs): mode, motion,
        run_id, s, progress, x, cmd, v, goal, tau, limited, pose, stats."""
        got: queue.Queue[dict[str, Any]] = queue.Queue(maxsize=1)

        def on_sample(sample: zenoh.Sample) -> None:
            with contextlib.suppress(ValueError, queue.Full):
                got.put_nowait(json.loads(sample.payload.to_bytes()))

        sub = self.session.declare_subscriber(self.keys.state, on_sample)
        wait = self.timeout if timeout is None else timeout
        try:
            return got.get(timeout=wait)
        except queue.Empty:
            raise DmpdError(
                f"{self.keys.state}: no state within {wait:g} s (is the generator running?)", self.keys.state
            ) from None
        finally:
            sub.undeclare()

    def goal_stream(self) -> GoalStream:
        """A publisher on ``<prefix>/goal`` for a program that streams goals (see :class:`GoalStream`)."""
        return GoalStream(self)

    def goal(self, xyz: Sequence[float]) -> None:
        """One retarget, checked (a person's command): waits up to PUT_CHECK_SECONDS for a rejection, then
        until the daemon's status shows the goal (the running goal, or the one the next play takes). A put
        has no reply, and a router's access policy drops a forbidden put without a word: without this a
        refused goal would look taken. To stream goals use :meth:`goal_stream`."""
        goal = [float(v) for v in xyz]
        self.put_checked(self.keys.goal, goal)
        self._confirm(self.keys.goal, "goal", goal)

    def tau(self, seconds: float) -> None:
        """A new duration for the running motion, checked like :meth:`goal`: taken once the daemon's status
        shows it (a put dropped by an access policy, or one with nothing playing, is an error)."""
        tau = float(seconds)
        self.put_checked(self.keys.tau, tau)
        self._confirm(self.keys.tau, "tau", tau)

    def _confirm(self, key: str, field: str, value: Any) -> None:
        deadline = time.monotonic() + GOAL_CONFIRM_SECONDS
        while (shown := self.status().get(field)) != value:
            if time.monotonic() >= deadline:
                raise DmpdError(
                    f"{key}: the daemon does not show the {field} {value} (its {field}: {shown}): the put "
                    "was dropped on the way (an access policy?) or another client changed it",
                    key,
                )
            time.sleep(0.05)  # the daemon's status follows the generator's a few times a second

    def obstacles(self, points: Sequence[Sequence[float]]) -> None:
        """Point obstacles: a put checked for a rejection only (the status does not show obstacles, so a
        put dropped by an access policy is not seen here)."""
        self.put_checked(self.keys.obstacles, [[float(v) for v in p] for p in points])


class GoalStream:
    """Goals for the running motion, as fast as a program produces them (>= 100 Hz): each :meth:`put` is a
    Zenoh put on a declared publisher (tens of microseconds, no reply awaited). The generator takes the
    newest goal each cycle (a goal superseded within the same cycle is never looked at). A goal it refuses
    (outside the workspace, not finite) changes nothing and comes back as an error event, collected in
    :attr:`errors` while the stream is open. With ``stamp`` each put carries
    the sender's CLOCK_MONOTONIC time, from which the generator measures put-to-command latency
    (benchmarks)."""

    def __init__(self, client: Client) -> None:
        self._key = client.keys.goal
        self._pub = client.session.declare_publisher(self._key)
        self.errors: queue.Queue[dict[str, Any]] = queue.Queue()
        self._sub = client.session.declare_subscriber(client.keys.events, self._on_event)
        self.sent = 0

    def _on_event(self, sample: zenoh.Sample) -> None:
        with contextlib.suppress(ValueError):
            e = json.loads(sample.payload.to_bytes())
            if isinstance(e, dict) and e.get("level") == "error" and e.get("key") == self._key:
                self.errors.put(e)

    def put(self, xyz: Sequence[float], stamp: bool = False) -> None:
        body = f"[{float(xyz[0])!r},{float(xyz[1])!r},{float(xyz[2])!r}]"
        if stamp:
            self._pub.put(body, attachment=time.monotonic_ns().to_bytes(8, "little"))
        else:
            self._pub.put(body)
        self.sent += 1

    def close(self) -> None:
        for d in (self._pub, self._sub):
            with contextlib.suppress(Exception):
                d.undeclare()

    def __enter__(self) -> GoalStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _ends_run(e: dict[str, Any], run_id: str) -> bool:
    """Whether a generator event says the run ended: a fault, a dead generator, an error of the run, or the
    run finished (or in an end mode)."""
    if e.get("level") == "error":
        return "fault" in e or "died" in str(e.get("message")) or e.get("run_id") == run_id
    return e.get("run_id") == run_id and bool(e.get("finished") or e.get("mode") in END_MODES)


def _run_id(run_id: str) -> str:
    """A run id as a key chunk (letters, digits, ``_.-``), else DmpdError naming it."""
    if not isinstance(run_id, str) or not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,127}", run_id):
        raise DmpdError(f"run id {run_id!r}: letters, digits, '_', '.', '-' (see `dmpctl runs`)", "run")
    return run_id


def _name(name: str) -> str:
    """A motion name checked here already: a path trick never becomes a key."""
    try:
        return check_motion_name("motion", name, "name")
    except PayloadError as e:
        raise DmpdError(str(e), "name") from None


def _decode(key: str, raw: bytes) -> Any:
    try:
        return json.loads(raw)
    except ValueError:
        raise DmpdError(f"{key}: malformed reply (not JSON): {raw[:80]!r}", key) from None


_NUMBER = (int, float)


def expect(key: str, reply: Any, fields: dict[str, type | tuple[type, ...]]) -> dict[str, Any]:
    """``reply`` if it is an object with each of ``fields`` of its type; else DmpdError naming the field:
    what the daemon sends always has them, so a reply without is not the daemon's to act on."""
    if not isinstance(reply, dict):
        raise DmpdError(f"{key}: malformed reply: expected a JSON object, got {type(reply).__name__}", key)
    for name, tp in fields.items():
        v = reply.get(name)
        if not isinstance(v, tp) or (isinstance(v, bool) and tp == _NUMBER):
            got = "nothing" if name not in reply else f"{type(v).__name__} {str(v)[:40]!r}"
            raise DmpdError(f"{key}: malformed reply: {name}: expected {_type_name(tp)}, got {got}", key)
    return reply


def _type_name(tp: type | tuple[type, ...]) -> str:
    if tp == _NUMBER:
        return "a number"
    return {str: "a string", dict: "an object", int: "an integer"}.get(tp, "a value")  # type: ignore[arg-type]


STATUS_FIELDS: dict[str, type | tuple[type, ...]] = {
    "mode": str,
    "version": str,
    "uptime": _NUMBER,
    "generator": dict,
}


def _what_to_play(
    goal: Sequence[float] | None, tau: float | None, start: str | Sequence[float] | None
) -> dict[str, Any]:
    """The goal, tau and start of a play request (a play's and a dry run's alike), those given only."""
    req: dict[str, Any] = {}
    if goal is not None:
        req["goal"] = list(goal)
    if tau is not None:
        req["tau"] = tau
    if start is not None:
        req["start"] = start if isinstance(start, str) else list(start)
    return req


PLAY_FIELDS: dict[str, type | tuple[type, ...]] = {"run_id": str, "motion": str, "expected_duration": _NUMBER}
DRY_RUN_FIELDS: dict[str, type | tuple[type, ...]] = {"motion": str, "feasible": bool}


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
