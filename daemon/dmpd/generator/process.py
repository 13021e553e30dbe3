"""The generator process and the daemon's handle on it (docs/ARCHITECTURE.md, "Generator process").

The daemon owns one :class:`GeneratorProcess`. ``start()`` spawns a fresh interpreter (multiprocessing
"spawn": nothing of the daemon's threads, asyncio loop or Zenoh session is inherited), which opens its own
Zenoh session in client mode to the daemon's first listen endpoint (Zenoh's threads start there, at normal
priority), then asks for SCHED_FIFO and its CPU for the loop thread alone (with SCHED_RESET_ON_FORK, so no
thread started later inherits it), opens the robot and runs :class:`dmpd.generator.loop.GeneratorLoop` with
the real clock. An exception in the loop is a FAULT: a blind jerk-limited stop, END, exit status 1. Messages
both ways are the typed messages of :mod:`dmpd.generator.messages`, pickled as plain dicts over a
multiprocessing Pipe; the generator's end is a :class:`dmpd.generator.pipe.DaemonPipe`, which never blocks
the loop (a daemon that stops reading gets coalesced statuses later, not a stopped arm). With
``runs.record`` the handle also creates the run record's ring (:mod:`dmpd.generator.record`, shared memory
made before the spawn and handed to the child with it): the loop packs each cycle into it, the daemon
reads it.

The generator leaves the daemon's session and process group before anything else (``os.setsid``) and
ignores SIGHUP and SIGINT: a terminal that closes or a Ctrl-C reaches the daemon, which stops the arm
smoothly and ends the generator by its word; a hangup never cuts the stream mid-motion. (The spawning
thread blocks the terminal's signals around the spawn, so that none arriving before ``setsid`` kills the
child: they stay pending and are discarded there.) A ``shutdown`` message, the daemon's end of the pipe
closing, or SIGTERM: a smooth stop, END to the robot, the Zenoh session closed, exit.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import multiprocessing
import os
import signal
import sys
from collections.abc import Sequence
from typing import Any

from dmpd.config import Config
from dmpd.generator import messages
from dmpd.generator.record import CycleRing, ring_size
from dmpd.robot import Backend, InProcessSim, RobotError, make_backend

log = logging.getLogger("dmpd.generator")

START_TIMEOUT = 15.0
"""Seconds ``start()`` waits for the generator to report the robot open (a spawn imports numpy, zenoh)."""
TERMINAL_SIGNALS = frozenset({signal.SIGHUP, signal.SIGINT, signal.SIGQUIT, signal.SIGTSTP})
"""What a terminal sends its session's foreground group (hangup, Ctrl-C, Ctrl-\\, Ctrl-Z): blocked while the
generator is spawned, discarded in it once it has its own session."""
IGNORED_SIGNALS = (signal.SIGHUP, signal.SIGINT)
"""Signals the generator ignores for good (it stops on the daemon's word or SIGTERM only)."""


class GeneratorError(RuntimeError):
    """The generator process could not start, or died."""


def make_backend_for(config: Config) -> Backend:
    """The robot backend ``config.robot`` describes (not yet open): :func:`dmpd.robot.make_backend`."""
    return make_backend(config.robot)


def connect_endpoints(config: Config) -> list[str]:
    """Where the generator's client session connects: the daemon's first listen endpoint, with a wildcard
    address (0.0.0.0, [::]) replaced by the loopback address."""
    if not config.zenoh.listen:
        raise GeneratorError("zenoh.listen: the daemon listens nowhere, so the generator cannot connect")
    ep = config.zenoh.listen[0].replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:")
    return [ep]


def run_generator(
    config: Config, conn: Any, connect: Sequence[str] | None = None, ring_buffer: Any = None
) -> int:
    """The generator process' main: returns the exit status (0 after a clean shutdown). ``ring_buffer``:
    the run record's shared memory (formatted by the daemon), or None."""
    import zenoh

    from dmpd import logs
    from dmpd.bus.session import generator_config
    from dmpd.generator.loop import GeneratorLoop
    from dmpd.generator.pipe import DaemonPipe
    from dmpd.generator.timing import RealClock, configure_realtime, quiet_heap

    logs.configure(logging.INFO, "dmpd-generator")
    shutdown = {"asked": False, "loop": None}

    def on_signal(signum: int, frame: object) -> None:  # a flag only: the loop stops at its next cycle
        shutdown["asked"] = True
        if shutdown["loop"] is not None:
            shutdown["loop"].request_shutdown()

    signal.signal(signal.SIGTERM, on_signal)
    for signum in IGNORED_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    pipe = DaemonPipe(conn) if conn is not None else None
    endpoints = list(connect) if connect is not None else connect_endpoints(config)
    session = zenoh.open(generator_config(config.zenoh, endpoints))  # its threads: normal priority
    warnings = configure_realtime(config.generator.priority, config.generator.cpu)  # this thread only
    loop = None
    try:
        backend = make_backend_for(config)
        if isinstance(backend, InProcessSim):  # no record of every command: it grew with every play
            backend.controller.record = False
        ring = CycleRing(ring_buffer) if ring_buffer is not None else None
        loop = GeneratorLoop(config, backend, session, RealClock(), pipe, ring=ring)
        shutdown["loop"] = loop
        for w in warnings:
            loop.publish_event("warning", w)
        try:
            loop.open()
        except (RobotError, OSError) as e:
            reason = f"robot: cannot open the session ({e})"
            log.error(reason)
            if pipe is not None:
                pipe.send(messages.Fault(reason).to_wire())
            return 1
        if shutdown["asked"]:
            loop.request_shutdown()
        try:
            with quiet_heap():
                loop.run()
        except Exception as e:  # already stopped blind and ENDed by the loop; the daemon restarts us
            log.error("the generator loop failed: %s", e)
            return 1
        return 0
    finally:
        if loop is not None:
            loop.backend.close()
            loop.close()
        session.close()
        if pipe is not None:
            pipe.close()  # what the daemon has not taken yet (the last finished, a fault), briefly


def _leave_the_terminal() -> None:
    """Own session and process group, SIGHUP and SIGINT ignored, the terminal's signals that arrived while
    they were blocked (since the spawn) discarded, the signal mask as it was before the spawn."""
    os.setsid()
    for signum in TERMINAL_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)  # discards one pending
    signal.pthread_sigmask(signal.SIG_UNBLOCK, TERMINAL_SIGNALS)
    for signum in TERMINAL_SIGNALS - set(IGNORED_SIGNALS):
        signal.signal(signum, signal.SIG_DFL)


def _child(config: Config, conn: Any, connect: Sequence[str] | None, ring_buffer: Any = None) -> None:
    _leave_the_terminal()
    sys.exit(run_generator(config, conn, connect, ring_buffer))


class GeneratorProcess:
    """The daemon's handle on the generator process (see the module docstring and ARCHITECTURE.md).

    ``connect``: Zenoh endpoints for the generator's client session (default: the daemon's first listen
    endpoint, see :func:`connect_endpoints`).
    """

    def __init__(self, config: Config, connect: Sequence[str] | None = None) -> None:
        self.config = config
        self._connect = None if connect is None else list(connect)
        self._proc: Any = None
        self._conn: Any = None
        self.status: dict[str, Any] = {}
        self.ready: dict[str, Any] | None = None
        self._pending: list[dict[str, Any]] = []
        self.ring: CycleRing | None = None
        """The run record's ring this generator writes (``runs.record``), None before ``start``."""

    @property
    def connection(self) -> Any:
        """The daemon's end of the pipe (for ``loop.add_reader``); None before ``start``."""
        return self._conn

    def start(self, timeout: float = START_TIMEOUT) -> None:
        """Spawn the generator; return once it reports the robot open, else raise GeneratorError."""
        if self._proc is not None:
            raise GeneratorError("start: the generator was already started")
        connect = self._connect if self._connect is not None else connect_endpoints(self.config)
        ctx = multiprocessing.get_context("spawn")
        parent, child = ctx.Pipe()
        buffer = ctx.RawArray(ctypes.c_ubyte, ring_size()) if self.config.runs.record else None
        if buffer is not None:
            self.ring = CycleRing(buffer, init=True)
        proc = ctx.Process(target=_child, args=(self.config, child, connect, buffer), name="dmpd-generator")
        # the child inherits this thread's mask: a hangup or Ctrl-C before it has its own session stays
        # pending there (and is discarded), instead of killing it while it starts
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, TERMINAL_SIGNALS)
        try:
            proc.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        child.close()
        self._proc, self._conn = proc, parent
        while True:
            if not parent.poll(timeout):
                self.shutdown()
                raise GeneratorError(f"start: the generator did not report ready within {timeout:g} s")
            try:
                msg = parent.recv()
            except EOFError:
                proc.join(1.0)
                raise GeneratorError(f"start: the generator exited (status {proc.exitcode})") from None
            try:
                typed = messages.from_wire(msg)
            except messages.UnknownMessage as e:
                self.shutdown()
                raise GeneratorError(f"start: a message this daemon refuses ({e})") from None
            if isinstance(typed, messages.Ready):
                self.ready = msg
                return
            if isinstance(typed, messages.Fault):
                self.shutdown()
                raise GeneratorError(f"start: {typed.reason}")
            self._keep(msg)

    def _send(self, msg: messages.ToGenerator) -> None:
        if self._conn is None or not self.is_alive():
            raise GeneratorError(f"{msg.op}: the generator is not running")
        self._conn.send(msg.to_wire())

    def play(self, plan: dict[str, Any], deadline_ns: int | None = None) -> None:
        """Hand a plan to the generator (validated again there; a refusal comes back as ``Rejected``), to
        start by ``deadline_ns`` (CLOCK_MONOTONIC ns; None: no deadline)."""
        self._send(messages.Play(plan, deadline_ns))

    def stop(self) -> None:
        self._send(messages.Stop())

    def acknowledge(self, ack_id: str | None = None) -> None:
        """Ask for a fault to be cleared; the outcome comes back as :class:`messages.Acked` with this id once
        the robot answered (or did not, within robot.open_timeout)."""
        self._send(messages.Ack(ack_id))

    def use_arm_model(self, model: dict[str, Any]) -> None:
        """Hand the generator the identified arm model kept in the state directory."""
        self._send(messages.UseArmModel(model))

    def _keep(self, msg: dict[str, Any]) -> None:
        """Hold one received message for ``poll`` (as received: the supervisor refuses an unknown one, by
        name); a :class:`messages.Status` is also the newest status."""
        with contextlib.suppress(messages.UnknownMessage):
            if isinstance(messages.from_wire(msg), messages.Status):
                self.status = msg
        self._pending.append(msg)

    def poll(self) -> list[dict[str, Any]]:
        """Messages from the generator since the last poll (non-blocking)."""
        if self._conn is not None:
            try:
                while self._conn.poll():
                    self._keep(self._conn.recv())
            except (EOFError, OSError):
                self._conn.close()
                self._conn = None
        out, self._pending = self._pending, []
        return out

    def is_alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    @property
    def pid(self) -> int | None:
        """The generator's process id (for signals and systemd), None before ``start``."""
        return None if self._proc is None else self._proc.pid

    @property
    def exitcode(self) -> int | None:
        return None if self._proc is None else self._proc.exitcode

    def shutdown(self, timeout: float = 2.0) -> None:
        """Smooth stop, END to the robot, Zenoh closed, process joined (SIGTERM, then SIGKILL, if it hangs).

        Idempotent."""
        proc = self._proc
        if proc is None:
            return
        if proc.is_alive() and self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.send(messages.Shutdown().to_wire())
        proc.join(timeout)
        if proc.is_alive():
            log.warning("generator did not exit within %.1f s: SIGTERM", timeout)
            proc.terminate()
            proc.join(timeout)
        if proc.is_alive():
            log.error("generator ignores SIGTERM: SIGKILL")
            proc.kill()
            proc.join(1.0)
        self.poll()
        if self._conn is not None:
            self._conn.close()
            self._conn = None
