"""The inputs of a cycle: the daemon's pipe and the bus, taken without blocking and validated cheaply.

The newest goal, tau, stop and obstacles come from the Zenoh subscribers (RingChannel(1), polled with
``try_recv``; no Python callbacks in this process), the daemon's messages (play, stop, ack, shutdown) from
the pipe. Every value is validated with :mod:`dmpd.bus.payloads`: a rejected one changes nothing and
publishes an error event naming the key and the reason on ``events``; an accepted goal, tau or obstacles
put is a debug event (at most one per key every ``ACCEPTED_EVERY`` s, counting the ones it stands for: a
stream of goals at 500 Hz must not cost the cycle an event each), published a cycle or two later on a cycle of
its own (``defer_event``), not on top of the put's own work.

May touch: its own state (below), the play (``play``, ``stop``, the running integrator's goal, tau and
obstacles, ``_retargeted``), the arm's health (``acknowledge``), the robot I/O's ``put_t_ns`` (benchmarks'
put timestamps), ``request_shutdown`` and the telemetry's ``publish_event`` and ``defer_event``.
"""

from __future__ import annotations

import select
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from dmpd.bus.payloads import PayloadError, decode_json, parse_goal, parse_obstacles, parse_tau
from dmpd.generator import messages
from dmpd.generator.modes import Mode

INPUT_KEYS = ("goal", "tau", "stop", "obstacles")
"""The bus keys the generator subscribes to (names of :class:`dmpd.bus.keys.Keys`)."""
ACCEPTED_EVERY = 0.1
"""Seconds between the debug events of accepted puts on one key (the ones between are counted)."""


class Inputs:
    """The inputs, a part of :class:`dmpd.generator.loop.GeneratorLoop` (its state is the loop's)."""

    bus_goal: np.ndarray | None
    obstacles: np.ndarray

    def _init_inputs(self, conn: Any, session: Any) -> None:
        self.conn = conn
        # the pipe's readiness by one poll object registered once (Connection.poll builds a selector per
        # call: 2.6-4.8 us a cycle against 0.3 us)
        self._pipe_ready: Callable[[], Any] = conn.poll if conn is not None else (lambda: False)
        if conn is not None and hasattr(conn, "fileno"):
            poller = select.poll()
            poller.register(conn.fileno(), select.POLLIN)
            self._pipe_ready = lambda: poller.poll(0)
        self.bus_goal = None  # a goal put while no run takes it: the next play without a goal will
        self.obstacles = np.zeros((0, 3))
        self._accepted: dict[str, tuple[int, int]] = {}  # key -> (cycle of its last debug event, since)
        self._subs: list[tuple[str, Any]] = []
        if session is not None:
            for name in INPUT_KEYS:
                sub = session.declare_subscriber(getattr(self.keys, name), zenoh.handlers.RingChannel(1))
                self._subs.append((name, sub))

    def _close_inputs(self) -> None:
        for _, sub in self._subs:
            sub.undeclare()
        self._subs.clear()

    def _poll_pipe(self) -> None:
        conn = self.conn
        if conn is None:
            return
        try:
            while self._pipe_ready():
                self.handle(conn.recv())
        except (EOFError, OSError):  # the daemon is gone: stop smoothly and exit
            self.conn = None
            self.request_shutdown()

    def _poll_bus(self) -> None:
        for name, sub in self._subs:
            sample = sub.try_recv()
            if sample is not None:
                attachment = sample.attachment
                t_put = 0
                if attachment is not None:
                    raw = attachment.to_bytes()
                    if len(raw) == 8:  # the sender's CLOCK_MONOTONIC ns (benchmarks)
                        t_put = int.from_bytes(raw, "little")
                if self.apply_put(name, sample.payload.to_bytes()) and t_put:
                    self.arm_io.put_t_ns = t_put

    def apply_put(self, name: str, payload: bytes) -> bool:
        """Apply one put on ``goal``, ``tau``, ``stop`` or ``obstacles``; False (and an error event) if
        rejected, in which case nothing changed."""
        key = getattr(self.keys, name)
        try:
            if name == "stop":
                self.stop("stop put on the bus")
                return True
            value = decode_json(key, payload)
            if name == "goal":
                goal = parse_goal(key, value, self.config.workspace)
                self.bus_goal = goal
                if self.mode in (Mode.PLAYING, Mode.SETTLING) and self.integ is not None:
                    self.integ.set_goal(goal)
                    self._retargeted()
                elif self.mode == Mode.APPROACH and self.plan is not None:
                    self.plan.goal = goal
            elif name == "tau":
                tau = parse_tau(key, value)
                if self.mode in (Mode.PLAYING, Mode.SETTLING) and self.integ is not None:
                    if self.coupling is not None:  # the same path in another time: only r's bound changes
                        self.coupling.set_tau(tau)
                    else:
                        self.integ.set_tau(tau)
                    self._retargeted(look_ahead=self.coupling is None)
                elif self.mode == Mode.APPROACH and self.plan is not None:
                    self.plan.tau = tau
                else:  # a duration belongs to a run: kept for "the next play" it would surprise someone
                    raise PayloadError(
                        key,
                        "",
                        f"nothing is playing ({self.mode.value}); give the duration with the play (--tau)",
                    )
            elif name == "obstacles":
                pts = parse_obstacles(key, value)
                self.obstacles = pts
                if self.integ is not None:
                    self.integ.set_obstacles(pts)
                    if self.coupling is not None:
                        self.coupling.restart()
            else:
                raise ValueError(f"{name}: not an input key of the generator")
        except PayloadError as e:
            self.publish_event("error", str(e), key=e.key, field=e.field, reason=e.reason)
            return False
        if name != "stop":
            self._put_accepted(name, key, value)
        return True

    def _put_accepted(self, name: str, key: str, value: Any) -> None:
        """The debug event of an accepted put (or its count, until ``ACCEPTED_EVERY`` has passed)."""
        last, since = self._accepted.get(name, (-(10**9), 0))
        if (self.cycle_index - last) * self.dt < ACCEPTED_EVERY:
            self._accepted[name] = (last, since + 1)
            return
        self._accepted[name] = (self.cycle_index, 0)
        more = f" ({since} more accepted since the last of these)" if since else ""
        self.defer_event(
            "debug",
            f"{name} put accepted in {self.mode.value}: {value}{more}",
            key=key,
            value=value,
            coalesced=since,
        )

    def handle(self, msg: Any) -> None:
        """One message from the daemon (play, stop, ack, shutdown); bad messages are reported, not raised."""
        try:
            typed = messages.from_wire(msg)
        except messages.UnknownMessage:
            typed = None
        if isinstance(typed, messages.Play):
            self.play(typed)
        elif isinstance(typed, messages.Stop):
            self.stop("stop from the daemon")
        elif isinstance(typed, messages.Ack):
            self.acknowledge(typed.id)
        elif isinstance(typed, messages.Shutdown):
            self.request_shutdown()
        elif isinstance(typed, messages.UseArmModel):
            refused = self.identification.adopt(typed.model)
            if refused:
                self.publish_event("error", refused)
        else:  # not a message of the protocol, or one the daemon never sends
            self.publish_event("error", f"plan: unknown message {str(msg)[:80]!r}")
