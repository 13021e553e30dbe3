"""The MELFA real-time external control (MXT) driver over UDP: a :class:`~dmpd.robot.state.Backend`.

Session: NULL with the monitor types wanted (:data:`dmpd.robot.session.MONITORS`), the current pose from the
reply, then one MOVE per cycle with an absolute pose (x, y, z from the caller; a, b, c, additional axes and
structural flags held from the NULL reply), END on close.

A real controller answers on its own clock, at its next cycle boundary or a cycle or two later, so the
driver never waits for a reply in the cycle: ``receive()`` takes what has arrived (every datagram stamped by
the kernel on receipt, :mod:`dmpd.robot.arrival`) and returns the newest reply, by the controller's CCount
(one more per reply; an older one arriving after a newer is counted in ``late_replies`` and dropped; a
CCount far behind is a restarted program, taken). The
generator pairs a reply with its packet and locks its cycle onto the arrivals (:mod:`dmpd.generator.lock`).
No reply for ``lost_after`` seconds while packets go out is a lost link. ``probe()`` sends one NULL (opening a
closed session first), so a session is re-established over as many cycles as it takes without blocking.

A datagram that is not a reply is refused with its reason (counted in ``refused``, the last reason in
``refusal``, logged once per reason): from another address, shorter than a reply (64 bytes: controller
software older than H7, which has no RecvType1..3), or not a reply to our monitors. A datagram longer than
196 bytes is read as its first 196 (newer software may append fields; the length is logged once). Nothing the
network delivers can crash the driver.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import time
from collections.abc import Callable
from typing import Any

from numpy.typing import ArrayLike

from . import arrival, codec
from .session import MxtSession
from .state import LinkSilence, RobotError, RobotState

log = logging.getLogger("dmpd.robot.driver")

_RECV_SIZE = 2048  # larger than a packet so that long datagrams are seen as long, not truncated to 196
OPEN_WAIT_CYCLES = 4
"""Cycles ``open()`` waits for the reply to one NULL before it sends the next (a reply comes at the
controller's next boundary plus up to two cycles)."""
LATE_WINDOW = 16
"""A reply up to this many CCounts older than the newest taken is late (overtaken on the way) and dropped;
one further back is a controller whose program restarted (its CCount starts again at 0) and is taken."""
PRE_H7 = (
    "the controller's software is older than H7: its replies are 64 bytes, without RecvType1..3 "
    "(dmpd needs the 196-byte packet of H7 or later; docs/melfa.md)"
)


class MelfaDriver:
    """UDP client of a MELFA controller running ``Mxt 1,0,<filter ms>`` (or of ``dmpd-melfa-sim``).

    ``host``/``port``: the controller; ``cycle``: its control cycle in seconds (7.11 ms on CR750/CR751,
    CR800-Q and CRn-500 with H7 software, 3.5 ms on CR800-R/D); ``lost_after``: seconds without a reply
    (while packets go out) that are a lost link; ``open_timeout``: seconds ``open()`` waits for the NULL
    reply; ``alarm_bit_top``: first output signal carrying the alarm number (None: not read, see
    docs/melfa.md); ``filter_ms``, ``servo_lag``: the controller's known delays (the Mxt line's filter, the
    encoders' lag; see :class:`~dmpd.robot.state.Backend`), not sent anywhere: the caller's model of a
    healthy arm; ``local``: (address, port) to bind, port 0 = any.
    """

    timebase = "monotonic"

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 10000,
        *,
        cycle: float = 0.00711,
        lost_after: float = 0.1,
        open_timeout: float = 1.0,
        alarm_bit_top: int | None = None,
        filter_ms: float = 10.0,
        servo_lag: float = 0.02,
        local: tuple[str, int] = ("0.0.0.0", 0),
    ) -> None:
        if not isinstance(port, int) or not 0 < port < 65536:
            raise ValueError(f"port: must be 1..65535, got {port!r}")
        if not (isinstance(cycle, (int, float)) and 0 < cycle < 1):
            raise ValueError(f"cycle: must be a positive number of seconds below 1, got {cycle!r}")
        if isinstance(lost_after, bool) or not (isinstance(lost_after, (int, float)) and 0 < lost_after < 60):
            raise ValueError(f"lost_after: must be a number of seconds in (0, 60), got {lost_after!r}")
        if not open_timeout > 0:
            raise ValueError(f"open_timeout: must be > 0 s, got {open_timeout!r}")
        try:
            infos = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise ValueError(f"host: cannot resolve {host!r}: {exc}") from None
        self.peer: tuple[str, int] = infos[0][4][:2]
        self.cycle = float(cycle)
        self._cycle_ns = round(self.cycle * 1e9)
        self.lost_after = float(lost_after)
        if not (isinstance(filter_ms, (int, float)) and 0 <= filter_ms <= 1000):
            raise ValueError(f"filter_ms: must be 0..1000 ms, got {filter_ms!r}")
        if not (isinstance(servo_lag, (int, float)) and 0 <= servo_lag <= 1):
            raise ValueError(f"servo_lag: must be 0..1 s, got {servo_lag!r}")
        self.filter_ms = float(filter_ms)
        self.servo_lag = float(servo_lag)
        self.open_timeout = float(open_timeout)
        self.alarm_bit_top = alarm_bit_top
        self.local = local
        self._session = MxtSession(alarm_bit_top=alarm_bit_top)
        self._sock: socket.socket | None = None
        self._poller: Any = None
        self._buf = bytearray(_RECV_SIZE)
        self._view = memoryview(self._buf)
        self._probing = False
        self.opened_sent_ns = 0
        self._silence = LinkSilence(self._cycle_ns)
        self._newest_ccount: int | None = None
        self._logged: set[str] = set()
        self._now_ns = time.monotonic_ns
        self._stamped = True  # arrival times from the kernel's stamps (CLOCK_MONOTONIC)
        self.replies = 0
        self.late_replies = 0
        self.superseded: list[RobotState] = []
        """The replies the last ``receive`` read but did not return (a newer one came with them, or they
        were overtaken on the way), oldest first: for the run record, which keeps every reply."""
        self.refused = 0
        self.refusal: str | None = None
        self.reset_on_ack = False  # a real controller is reset by its operator (RESET, then the program)
        self.dropped_foreign = 0
        self.dropped_malformed = 0

    def bind_clock(self, clock: Any) -> None:
        """Measure on ``clock`` if it is virtual (a test that sets the pace itself: the silence of a link is
        then the loop's time, and a reply's arrival is when it was read); a real clock is CLOCK_MONOTONIC,
        on which the kernel stamps every reply."""
        if getattr(clock, "virtual", False):  # (``timebase`` stays: read times carry no controller phase)
            self._now_ns = clock.now_ns
            self._stamped = False

    @property
    def silent_for(self) -> float:
        """Seconds without a reply while packets go out (:class:`~dmpd.robot.state.LinkSilence`)."""
        return self._silence.seconds(self._now_ns())

    @property
    def link_lost(self) -> bool:
        return self.silent_for >= self.lost_after

    @property
    def is_open(self) -> bool:
        return self._sock is not None

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound (address, port) while open."""
        return self._sock.getsockname() if self._sock is not None else None

    # ------------------------------------------------------------------------------------------ session
    def open(self) -> RobotState:
        """Bind, send NULL until the controller answers (``open_timeout``); hold its pose."""
        if self._sock is not None:
            raise RobotError("open: the session is already open")
        self._bind()
        give_up = time.monotonic() + self.open_timeout
        try:
            while time.monotonic() < give_up:
                self._send(self._session.null())
                sent = self._silence.sent_ns
                state = self._await(self._session.hold_from, OPEN_WAIT_CYCLES * self.cycle, give_up)
                if state is not None:
                    sent, state = self._half_cycle_null(sent, state, give_up)
                    self.opened_sent_ns = sent
                    log.info("MXT session open with %s:%d", *self.peer)
                    return state
        except RobotError:
            self._close_socket()
            raise
        self._close_socket()
        why = f"; {self.refused} datagrams refused, the last: {self.refusal}" if self.refused else ""
        raise RobotError(
            f"open: no MXT reply from {self.peer[0]}:{self.peer[1]} within {self.open_timeout:g} s "
            f"(is the Mxt program running, the key switch on AUTOMATIC, the address right?){why}"
        )

    def _half_cycle_null(self, sent: int, state: RobotState, give_up: float) -> tuple[int, RobotState]:
        """The round trip the lock takes the reply delay L from (``ArmLock.start``: L = rtt // cycle): that of
        a NULL sent half a cycle after the first reply. The first NULL left at any phase of the controller's
        cycle and waited up to a whole cycle for its boundary, so a fraction of a millisecond of latency made
        its rtt a cycle longer (L one too many) whenever it left just after a boundary. Half a cycle after a
        reply, a NULL is taken at the next boundary: rtt = (L + 1/2) cycles, half a cycle of margin on either
        side. (sent, state) of the first NULL if the second is not answered in time, or on a virtual clock
        (``bind_clock``: there a reply's arrival is when it was read, no phase of the controller's)."""
        if not self._stamped:
            return sent, state
        half = round(self.cycle * 0.5e9)
        wait_ns = state.arrival_ns + half - time.monotonic_ns()
        if wait_ns > 0:
            time.sleep(wait_ns / 1e9)
        self._send(self._session.null())
        again = self._await(self._session.hold_from, OPEN_WAIT_CYCLES * self.cycle, give_up)
        return (self._silence.sent_ns, again) if again is not None else (sent, state)

    def _bind(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(self.local)
        except OSError as exc:
            sock.close()
            raise RobotError(f"open: cannot bind {self.local}: {exc}") from exc
        arrival.enable(sock)
        sock.setblocking(False)
        self._sock = sock
        self._poller = select.poll()
        self._poller.register(sock.fileno(), select.POLLIN)
        self._session = MxtSession(alarm_bit_top=self.alarm_bit_top)
        self._silence.unanswered_ns = 0
        self._newest_ccount = None

    def probe(self) -> None:
        """One NULL (``receive`` reads its reply, whose pose and orientation are then held); binds a new
        socket first if the session is closed. Moves nothing."""
        if self._sock is None:
            self._bind()
        self._send(self._session.null())
        self._probing = True

    def send(self, position: ArrayLike) -> None:
        """One MOVE to x, y, z in metres (ValueError for a bad position, nothing sent)."""
        if self._sock is None or self._session.held is None:
            raise RobotError("send: the session is not open (call open() first)")
        self._send(self._session.move(position))
        self._probing = False

    def receive(self, wait: float = 0.0) -> RobotState | None:
        """The newest reply that arrived since the last call (None if none), waiting at most ``wait``
        seconds for one when none has."""
        if self._sock is None:
            return None
        parse = self._session.hold_from if self._probing else self._session.parse
        self.superseded.clear()
        state = self._read(parse)
        if state is None and wait > 0 and self._silence.unanswered_ns:
            state = self._await(parse, wait, time.monotonic() + wait)
        if state is None and self.link_lost and "lost" not in self._logged:
            self._logged.add("lost")
            log.error("MXT link to %s:%d lost: no reply for %.1f ms", *self.peer, 1000 * self.silent_for)
        return state

    def close(self) -> None:
        """Send END, wait at most a few cycles for its reply, close the socket; idempotent."""
        if self._sock is None:
            return
        try:
            self._send(self._session.end())
            self._await(self._session.parse, OPEN_WAIT_CYCLES * self.cycle, time.monotonic() + 1.0)
        except RobotError as exc:
            log.warning("END not delivered: %s", exc)
        finally:
            self._close_socket()
            log.info("MXT session with %s:%d closed", *self.peer)

    def __enter__(self) -> MelfaDriver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------ I/O
    def _close_socket(self) -> None:
        sock, self._sock = self._sock, None
        self._poller = None
        self._silence.unanswered_ns = 0
        if sock is not None:
            sock.close()

    def _send(self, data: bytes) -> None:
        assert self._sock is not None
        try:
            self._sock.sendto(data, self.peer)
        except BlockingIOError:
            log.warning("send to %s:%d would block: packet dropped", *self.peer)
        except OSError as exc:
            raise RobotError(f"send to {self.peer[0]}:{self.peer[1]} failed: {exc}") from exc
        self._silence.sent(self._now_ns())

    def _refuse(self, reason: str, key: str) -> None:
        self.refused += 1
        self.refusal = reason
        if key not in self._logged:  # once per kind: a controller that keeps doing it must not flood
            self._logged.add(key)
            log.warning("refused a datagram: %s", reason)

    def _take(self, size: int, sender: tuple, parse: Callable[[memoryview], RobotState]) -> RobotState | None:
        """The reply in the datagram just read, or None (refused, with the reason)."""
        if sender[:2] != self.peer:
            self.dropped_foreign += 1
            self._refuse(f"from {sender[0]}:{sender[1]}, not the controller", "foreign")
            return None
        if size < codec.PACKET_SIZE:
            self.dropped_malformed += 1
            if size == codec.PRE_H7_SIZE:
                self._refuse(PRE_H7, "pre-h7")
            else:
                self._refuse(f"{size} bytes, shorter than a {codec.PACKET_SIZE}-byte MXT reply", "short")
            return None
        if size > codec.PACKET_SIZE and "long" not in self._logged:
            self._logged.add("long")
            log.warning(
                "the controller's replies are %d bytes: reading the first %d", size, codec.PACKET_SIZE
            )
        try:
            return parse(self._view[: codec.PACKET_SIZE])
        except (codec.CodecError, RobotError) as exc:
            self.dropped_malformed += 1
            self._refuse(f"not a reply to our monitors: {exc}", f"parse:{type(exc).__name__}")
            return None

    def _read(self, parse: Callable[[memoryview], RobotState]) -> RobotState | None:
        """Every datagram waiting, without blocking; the newest reply by CCount, or None."""
        sock = self._sock
        assert sock is not None
        newest: RobotState | None = None
        while True:
            try:
                size, sender, arrived = arrival.receive(sock, self._buf)
            except (BlockingIOError, InterruptedError):
                return newest
            except OSError as exc:  # e.g. ICMP port unreachable surfaced by the kernel: the cycle goes on
                if "oserror" not in self._logged:
                    self._logged.add("oserror")
                    log.warning("receive from %s:%d failed: %s", *self.peer, exc)
                return newest
            state = self._take(size, sender, parse)
            if state is None:
                continue
            if not self._stamped:
                arrived = self._now_ns()
            last = self._newest_ccount
            if last is not None and 0 < (last - state.ccount) & 0xFFFFFFFF <= LATE_WINDOW:
                self.late_replies += 1  # older than one already taken: overtaken on the way
                state.arrival_ns = arrived
                self.superseded.append(state)
                continue
            self._newest_ccount = state.ccount
            state.arrival_ns = arrived
            self.replies += 1
            self._silence.answered(arrived)
            self._logged.discard("lost")
            if newest is not None:
                self.superseded.append(newest)
            newest = state

    def _await(
        self, parse: Callable[[memoryview], RobotState], wait: float, give_up: float
    ) -> RobotState | None:
        """Block until a reply arrives, at most ``wait`` seconds (and not past ``give_up``)."""
        until = min(time.monotonic() + wait, give_up)
        while True:
            state = self._read(parse)
            if state is not None:
                return state
            remaining = until - time.monotonic()
            if remaining <= 0 or self._poller is None:
                return None
            self._poller.poll(math.ceil(remaining * 1000))  # ms: never shorter than asked
