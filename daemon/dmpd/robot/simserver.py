"""``dmpd-melfa-sim``: the simulated MELFA controller behind a real UDP socket, clocked by the wall clock.

By default (``reply="boundary"``) the controller runs its own cycle on CLOCK_MONOTONIC, ``cycle (1 + drift)``
long, as a real one does (:mod:`dmpd.robot.clocked`): the latest packet of each cycle is taken at the cycle's
end and answered there (plus ``reply_delay`` cycles); a cycle without one holds the command and counts in
TCount; the Mxt line's timeout (``timeout_cycles``, MXTTOUT) counts empty cycles from Mxt's start. The server
counts what it saw of the PC's stream (:attr:`SimServer.counters`: packets taken, doubles, empty cycles, the
longest gap) so that a test can judge the stream from the controller's side.

With ``reply="immediate"`` the controller answers each packet at once (one control cycle of the model per
packet, the PC's clock). Between packets the server then watches the wall clock: once a client is moving,
every cycle that passes without its packet (beyond ``late_tolerance`` of a cycle of slack, for the PC's
scheduling jitter) counts in TCount and advances the model one cycle with the command held; more than
``timeout_cycles`` in a row end the Mxt line (comm_timeout alarm, no more replies until reset).

Alarms latch until reset: ``SimServer.reset()`` in-process, or ``kill -USR1 <pid>`` for the program (no
packet can reset a controller alarm, as on the real one where the operator resets it on the pendant). The
reset also starts the program again: as on a real controller, END ends ``Mxt`` and the program, and nothing
is answered until then (``--loop``: the program loops back to ``Mxt`` after END instead).

Faults (:class:`dmpd.robot.controller.Faults`, and an alarm) are injected with ``SimServer.inject(...)``, or
for the program with ``--fault SPEC`` (from the start) and ``--fault-on-usr2 SPEC`` (on ``kill -USR2``);
``SPEC`` is e.g. ``lag=10``, ``freeze``, ``drop_every=5``, ``late=0.02``, ``alarm=speed_exceed``.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import json
import logging
import math
import os
import queue
import select
import signal
import socket
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from . import arrival
from .clocked import ControllerClock, stream_counters
from .controller import DEFAULT_ALARM_BIT_TOP, SimConfig, SimController, check_faults, parse_faults

log = logging.getLogger("dmpd.robot.sim")

_RECV_SIZE = 2048


class SimServer:
    """A :class:`SimController` served over UDP on ``host:port`` (port 0 = ephemeral, see ``.port``).

    ``start()`` runs the socket loop in a thread (tests), ``run()`` in the caller's thread (the program);
    ``stop()`` ends it. Options other than host, port, late_tolerance and priority (SCHED_FIFO of the serving
    thread, 0: none) are :class:`SimConfig` fields.
    """

    def __init__(
        self,
        controller: SimController | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        late_tolerance: float = 0.5,
        priority: int = 0,
        **options: object,
    ) -> None:
        if controller is not None and options:
            raise ValueError("SimServer: give either a controller or SimConfig options, not both")
        if not (math.isfinite(late_tolerance) and late_tolerance >= 0):
            raise ValueError(f"late_tolerance: must be >= 0 cycles, got {late_tolerance!r}")
        self.controller = controller if controller is not None else SimController(SimConfig(**options))  # type: ignore[arg-type]
        self.late_tolerance = late_tolerance
        self.priority = priority
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise OSError(f"dmpd-melfa-sim: cannot bind {host}:{port}: {exc}") from exc
        self.host, self.port = self._sock.getsockname()[:2]
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_w.setblocking(False)
        self._running = False
        self._thread: threading.Thread | None = None
        self._requests: queue.SimpleQueue[tuple[object, threading.Event]] = queue.SimpleQueue()
        self._late: list[tuple[float, int, bytes, tuple]] = []  # (due, seq, reply, address), a heap
        self._late_seq = 0
        self.clock: ControllerClock | None = None
        """The controller's own cycle (``reply="boundary"``), from the start of serving."""

    @property
    def address(self) -> tuple[str, int]:
        return (self.host, self.port)

    @property
    def counters(self) -> dict[str, int]:
        """What the controller saw of the stream: ``taken``, ``doubles`` (a packet overwritten by a later one
        of the same cycle), ``empty`` (cycles without one while the client moves), ``longest_gap`` (cycles),
        ``tcount``; zeros for the immediate controller but TCount."""
        return stream_counters(self.clock, self.controller)

    @property
    def arrived(self) -> np.ndarray:
        """Every MOVE position that arrived, in order, as an (n, 3) array in metres: what the PC sent,
        including packets a later one of the same cycle overwrote (``controller.received`` holds the ones
        taken). The immediate controller takes every packet: the same."""
        if self.clock is None:
            return self.controller.received
        if not self.clock.arrived_mm:
            return np.empty((0, 3))
        return np.asarray(self.clock.arrived_mm) / 1000.0

    @property
    def pending_late(self) -> int:
        """Replies held back by the ``late`` fault, not sent yet."""
        return len(self._late)

    def start(self) -> SimServer:
        """Serve in a background thread; returns once the socket is listening."""
        if self._thread is not None:
            raise RuntimeError("SimServer already started")
        self._running = True
        self._announce()
        self._thread = threading.Thread(target=self._loop, name=f"melfa-sim:{self.port}", daemon=True)
        self._thread.start()
        return self

    def run(self) -> None:
        """Serve in this thread until :meth:`stop` (e.g. from a signal handler), then close the socket."""
        self._running = True
        self._announce()
        try:
            self._loop()
        finally:
            self._close()

    def stop(self) -> None:
        """Stop serving (idempotent). With ``start()``, waits for the thread and closes the socket; with
        ``run()``, only asks the loop to end (safe from a signal handler), and ``run()`` closes."""
        self._running = False
        self._wake()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join()
            self._close()

    def _call(self, fn: object, wait: bool) -> None:
        """Run ``fn()`` in the serving thread (the controller is not shared between threads)."""
        done = threading.Event()
        self._requests.put((fn, done))
        self._wake()
        if wait and self._running and threading.current_thread() is not self._thread:
            done.wait()

    def reset(self, *, wait: bool = True) -> None:
        """Clear a latched alarm and start the program again (the operator's reset and start). Safe from a
        signal handler with ``wait=False``."""
        self._call(self.controller.reset, wait)

    def inject(self, *, wait: bool = True, **faults: object) -> None:
        """Inject faults (:meth:`SimController.inject`; ValueError naming a bad one, checked here first)."""
        check_faults(faults)  # in the caller's thread, where an error belongs
        self._call(lambda: self.controller.inject(**faults), wait)

    def clear_faults(self, *, wait: bool = True) -> None:
        """Back to a healthy controller (a latched alarm stays until reset)."""
        self._call(self.controller.clear_faults, wait)

    def __enter__(self) -> SimServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------------------------------ loop
    def _announce(self) -> None:
        cfg = self.controller.config
        timing = (
            f"own clock, cycle {cfg.cycle * (1 + cfg.drift):.6f} s, answers at the boundary"
            + (f" + {cfg.reply_delay} cycles" if cfg.reply_delay else "")
            if cfg.reply == "boundary"
            else f"answers each packet at once, cycle {cfg.cycle:.5f} s per packet"
        )
        log.info(
            "listening on %s:%d (%s, filter %g ms, servo lag %g s, timeout %d cycles%s)",
            self.host,
            self.port,
            timing,
            cfg.filter_ms,
            cfg.servo_lag,
            cfg.timeout_cycles,
            ", 64-byte pre-H7 replies" if cfg.pre_h7 else "",
        )

    def _wake(self) -> None:
        # OSError: already closed, or the wake-up bytes fill the buffer (one pending is enough).
        with contextlib.suppress(OSError):
            self._wake_w.send(b"\0")

    def _close(self) -> None:
        for sock in (self._sock, self._wake_r, self._wake_w):
            sock.close()
        log.info("stopped serving on %s:%d", self.host, self.port)

    def _loop(self) -> None:
        if self.priority > 0:  # a real controller is hard real-time: its stand-in asks for SCHED_FIFO
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
            except (OSError, AttributeError) as exc:
                log.warning(
                    "priority: SCHED_FIFO %d not permitted (%s); serving at normal priority",
                    self.priority,
                    exc,
                )
        if self.controller.config.reply == "boundary":
            self._loop_clocked()
        else:
            self._loop_immediate()

    def _serve_requests(self) -> None:
        while not self._requests.empty():
            fn, done = self._requests.get()
            fn()  # type: ignore[operator]
            done.set()

    def _loop_clocked(self) -> None:
        """The controller's own clock: sleep to its next event (a boundary, a reply due, a request), take
        datagrams as they arrive, run the boundaries, send what falls due."""
        ctl = self.controller
        clock = self.clock = ControllerClock(ctl, time.monotonic_ns())
        sock, wake = self._sock, self._wake_r
        arrival.enable(sock)
        sock.setblocking(False)
        buf = bytearray(_RECV_SIZE)
        late = self._late
        while self._running:
            now = time.monotonic_ns()
            nxt = clock.next_event_ns()
            if late:
                nxt = min(nxt, round(late[0][0] * 1e9))
            readable, _, _ = select.select((sock, wake), (), (), max(0.0, (nxt - now) / 1e9))
            now = time.monotonic_ns()
            if wake in readable:
                wake.recv(64)
                self._serve_requests()
            if sock in readable:  # every datagram waiting, each in the cycle it arrived in (kernel stamps)
                while True:
                    try:
                        size, sender, arrived = arrival.receive(sock, buf)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError as exc:
                        log.warning("receive failed: %s", exc)
                        break
                    clock.packet(memoryview(buf)[:size], sender, min(arrived, now))
            clock.advance(now)
            for _, reply, sender in clock.due(now):
                if ctl.faults.late > 0:
                    self._late_seq += 1
                    heapq.heappush(late, (time.monotonic() + ctl.faults.late, self._late_seq, reply, sender))
                else:
                    self._send(reply, sender)
            while late and late[0][0] <= time.monotonic():
                _, _, reply, sender = heapq.heappop(late)
                self._send(reply, sender)

    def _loop_immediate(self) -> None:
        ctl = self.controller
        cycle = ctl.config.cycle
        slack = cycle * self.late_tolerance
        deadline: float | None = None  # end of the cycle in which the moving client's packet is due
        sock, wake = self._sock, self._wake_r
        buf = bytearray(_RECV_SIZE)
        late = self._late
        while self._running:
            timeout = None if deadline is None else max(0.0, deadline + slack - time.monotonic())
            if late:
                due = max(0.0, late[0][0] - time.monotonic())
                timeout = due if timeout is None else min(timeout, due)
            readable, _, _ = select.select((sock, wake), (), (), timeout)
            while late and late[0][0] <= time.monotonic():
                _, _, reply, sender = heapq.heappop(late)
                self._send(reply, sender)
            if wake in readable:
                wake.recv(64)
                while not self._requests.empty():
                    fn, done = self._requests.get()
                    fn()  # type: ignore[operator]
                    if not ctl.moving:
                        deadline = None
                    done.set()
                continue
            if sock in readable:
                size, sender = sock.recvfrom_into(buf, _RECV_SIZE)
                reply = ctl.exchange(memoryview(buf)[:size], sender)
                if reply is not None and ctl.faults.late > 0:
                    self._late_seq += 1
                    heapq.heappush(late, (time.monotonic() + ctl.faults.late, self._late_seq, reply, sender))
                elif reply is not None:
                    self._send(reply, sender)
                if ctl.moving and sender == ctl.client:
                    deadline = time.monotonic() + cycle
                elif not ctl.moving:
                    deadline = None
                continue
            if deadline is not None and time.monotonic() >= deadline + slack:
                ctl.miss()
                deadline = deadline + cycle if (ctl.moving and ctl.active) else None

    def _send(self, reply: bytes, sender: tuple) -> None:
        try:
            self._sock.sendto(reply, sender)
        except OSError as exc:
            log.warning("reply to %s not sent: %s", sender, exc)


def _faults(text: str) -> dict[str, object]:
    try:
        faults = parse_faults(text)
        check_faults(faults)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return faults


def _joints(text: str) -> tuple[float, ...]:
    try:
        values = tuple(math.radians(float(v)) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not six comma-separated numbers: {text!r}") from None
    if len(values) != 6:
        raise argparse.ArgumentTypeError(f"needs six joint values in degrees, got {len(values)}")
    return values


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="dmpd-melfa-sim",
        description=(
            "Simulated MELFA controller (RV-3SB running 'Mxt 1,0,<filter ms>') over MXT real-time UDP, on "
            "its own clock by default (--reply boundary). Serves the first client. As a real Mxt program, "
            "it ends on END and answers nothing until restarted: send SIGUSR1 (kill -USR1 <pid>), which "
            "also resets a latched alarm (speed exceed, "
            "out of reach, joint range, communication timeout); --loop loops back to Mxt after END instead. "
            "Faults for testing: --fault SPEC, --fault-on-usr2 SPEC with SPEC e.g. lag=10 (cycles the arm "
            "follows late), freeze, drop_every=5, late=0.02 (s), alarm=speed_exceed; comma-separated."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    from dmpd import __version__

    ap.add_argument("--version", action="version", version=f"dmpd-melfa-sim {__version__}")
    ap.add_argument("--host", default="127.0.0.1", help="address to bind (0.0.0.0 for every interface)")
    ap.add_argument("--port", type=int, default=10000, help="UDP port (0 = any free port)")
    ap.add_argument("--cycle", type=float, default=0.00711, help="control cycle, s (0.0035 on CR800-R/D)")
    ap.add_argument(
        "--reply",
        choices=("boundary", "immediate"),
        default="boundary",
        help="boundary: the controller's own clock, the latest packet of each cycle taken and answered at "
        "its end (a real controller); immediate: one cycle per packet, answered at once (the PC's clock)",
    )
    ap.add_argument(
        "--reply-delay", type=int, default=0, choices=(0, 1, 2), help="boundary: cycles later it answers"
    )
    ap.add_argument(
        "--drift",
        type=float,
        default=0.0,
        help="boundary: the controller's cycle is cycle * (1 + DRIFT), e.g. 0.002 for a quartz 0.2 %% slow",
    )
    ap.add_argument(
        "--pre-h7",
        action="store_true",
        help="answer 64-byte replies, as controller software older than H7 (no RecvType1..3)",
    )
    ap.add_argument(
        "--alarm-keeps-program",
        action="store_true",
        help="an alarm does not stop the robot program: replies go on, reporting it (a real controller "
        "stops the program and falls silent until reset)",
    )
    ap.add_argument("--filter-ms", type=float, default=10.0, help="Mxt filter time constant, ms (0 = none)")
    ap.add_argument("--servo-lag", type=float, default=0.02, help="servo time constant, s (command->encoder)")
    ap.add_argument(
        "--dead-time",
        type=float,
        default=0.0,
        help="the encoders' dead time before the servo lag, s (whole cycles; 0 = none)",
    )
    ap.add_argument(
        "--timeout-cycles",
        type=int,
        default=-1,
        help="MXTTOUT: consecutive cycles without a packet, counted from Mxt's start, that end Mxt with a "
        "communication timeout (-1 = never, the commissioning setting)",
    )
    ap.add_argument(
        "--late-tolerance",
        type=float,
        default=0.5,
        help="fraction of a cycle a packet may be late before the cycle counts as missed (TCount)",
    )
    ap.add_argument(
        "--speed-margin", type=float, default=1.0, help="fraction of the joint speed limits allowed"
    )
    ap.add_argument(
        "--alarm-bit-top",
        type=int,
        default=DEFAULT_ALARM_BIT_TOP,
        help="output signal bit from which the alarm number is reported (RecvIOType = output)",
    )
    ap.add_argument(
        "--initial-joints",
        type=_joints,
        default=None,
        metavar="J1,...,J6",
        help="start joints in degrees (default 0,0,90,0,90,0)",
    )
    ap.add_argument(
        "--loop", action="store_true", help="after END the program loops back to Mxt (no restart needed)"
    )
    ap.add_argument(
        "--priority",
        type=int,
        default=0,
        help="SCHED_FIFO priority of the serving thread (a real controller is hard real-time; 0: normal)",
    )
    ap.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="CSV",
        help="on exit, write every MOVE position taken (m, one row a controller cycle with a packet) to CSV",
    )
    ap.add_argument(
        "--record-arrived",
        type=Path,
        default=None,
        metavar="CSV",
        help="on exit, write every MOVE position that arrived (m, in order, also one a later packet of the "
        "same cycle overwrote) to CSV",
    )
    ap.add_argument("--fault", type=_faults, default=None, metavar="SPEC", help="faults injected at start")
    ap.add_argument(
        "--fault-on-usr2", type=_faults, default=None, metavar="SPEC", help="faults injected on SIGUSR2"
    )
    ap.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``dmpd-melfa-sim``."""
    args = _parser().parse_args(argv)
    logging.basicConfig(
        level=args.log_level, stream=sys.stderr, format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    options: dict[str, object] = {
        "cycle": args.cycle,
        "filter_ms": args.filter_ms,
        "servo_lag": args.servo_lag,
        "dead_time": args.dead_time,
        "timeout_cycles": args.timeout_cycles,
        "speed_margin": args.speed_margin,
        "alarm_bit_top": args.alarm_bit_top,
        "loop_after_end": args.loop,
        "reply": args.reply,
        "reply_delay": args.reply_delay,
        "drift": args.drift,
        "pre_h7": args.pre_h7,
        "alarm_stops_program": not args.alarm_keeps_program,
    }
    if args.initial_joints is not None:
        options["initial_joints"] = args.initial_joints
    try:
        server = SimServer(
            host=args.host,
            port=args.port,
            late_tolerance=args.late_tolerance,
            priority=args.priority,
            **options,
        )
    except (ValueError, OSError) as exc:
        print(f"dmpd-melfa-sim: {exc}", file=sys.stderr)
        return 2
    # a long-running program must not grow
    server.controller.record = args.record is not None or args.record_arrived is not None
    if args.fault:
        server.controller.inject(**args.fault)
    print(f"dmpd-melfa-sim listening on {server.host}:{server.port}", flush=True)

    def _stop(signum: int, frame: object) -> None:
        server.stop()

    def _reset(signum: int, frame: object) -> None:
        server.reset(wait=False)

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGUSR1, _reset)
    if args.fault_on_usr2:
        usr2 = args.fault_on_usr2

        def _inject(signum: int, frame: object) -> None:
            server._call(lambda: server.controller.inject(**usr2), wait=False)

        signal.signal(signal.SIGUSR2, _inject)
    server.run()
    server.stop()
    # what the controller saw of the PC's stream, for whoever started it (a test, a benchmark)
    events = server.clock.events if server.clock is not None else []
    print(json.dumps({"stream": server.counters, "events": events}), flush=True)
    if args.record is not None:
        np.savetxt(args.record, server.controller.received, delimiter=",", header="x,y,z", comments="")
    if args.record_arrived is not None:
        np.savetxt(args.record_arrived, server.arrived, delimiter=",", header="x,y,z", comments="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
