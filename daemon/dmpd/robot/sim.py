"""The simulated controller as an in-process :class:`~dmpd.robot.state.Backend` (no socket, deterministic).

Every packet goes through the MXT codec bytes exactly as over UDP. With the controller's own clock (the
default, ``SimConfig.reply == "boundary"``) the controller runs its cycle on the generator's clock, bound with
``bind_clock`` (a virtual clock in tests: the controller's boundaries, drift and reply delay are then exact
and repeatable; :mod:`dmpd.robot.clocked`), takes the latest packet of each cycle and answers at its end, so
the generator meets the timing of a real controller without a socket. With ``reply == "immediate"`` the
controller's clock advances one cycle per exchanged packet (the reply is there at once), so a unit test runs
as fast as the model computes.

``skip(n)`` lets n cycles pass without a packet, as when the PC is late (immediate controller);
``disconnect()``/``reconnect()`` lose every packet meanwhile, as a pulled cable does. ``lost_after`` seconds
without a reply make a lost link, counted in the controller's cycles (immediate) or on the bound clock; a
reply the controller sends late (``Faults.late``) is a missing one.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from numpy.typing import ArrayLike

from . import codec
from .clocked import ControllerClock, stream_counters
from .controller import SimConfig, SimController
from .session import MxtSession
from .state import LinkSilence, RobotError, RobotState

log = logging.getLogger("dmpd.robot.sim")

_SENDER = "in-process"


class InProcessSim:
    """Backend around a :class:`SimController`; options are :class:`SimConfig` fields or ``controller=``.

    ``lost_after``: seconds without a reply that make ``link_lost`` True. ``reset_on_ack``: an
    acknowledgement of a FAULT is this controller's reset (:meth:`reset`, what an operator's RESET and start
    of the program do on a real one): the in-process simulator has no operation panel, so without it a
    latched alarm would stay until dmpd restarts. (Off, it behaves as a real controller: tests of that.)
    """

    def __init__(
        self,
        controller: SimController | None = None,
        *,
        lost_after: float = 0.1,
        reset_on_ack: bool = False,
        **options: object,
    ) -> None:
        if isinstance(lost_after, bool) or not (isinstance(lost_after, (int, float)) and 0 < lost_after < 60):
            raise ValueError(f"lost_after: must be a number of seconds in (0, 60), got {lost_after!r}")
        if controller is not None and options:
            raise ValueError("InProcessSim: give either a controller or SimConfig options, not both")
        if controller is None:
            try:
                controller = SimController(SimConfig(**options))  # type: ignore[arg-type]
            except TypeError as exc:
                raise ValueError(f"InProcessSim options: {exc} (SimConfig fields or lost_after)") from None
        self.controller = controller
        self.reset_on_ack = bool(reset_on_ack)
        cfg = controller.config
        self.cycle = cfg.cycle
        self.filter_ms = cfg.filter_ms
        self.servo_lag = cfg.servo_lag
        self.lost_after = float(lost_after)
        self.clocked = cfg.reply == "boundary"
        self._clock: Any = None
        self._now_ns = time.monotonic_ns
        self.timebase = "monotonic"
        self.clock: ControllerClock | None = None  # the controller's own cycle, from the first open
        self._pending_replies: list = []  # due before a reset or an injection, not yet received
        self._session = MxtSession(alarm_bit_top=cfg.alarm_bit_top)
        self._reply: bytes | None = None  # immediate: the reply to the last packet
        self._probing = False
        self._open = False
        self.connected = True
        self.missed = 0  # immediate: consecutive packets without a reply
        self._silence = LinkSilence(round(self.cycle * 1e9))
        self.opened_sent_ns = 0
        self.refused = 0
        self.refusal: str | None = None

    def bind_clock(self, clock: Any) -> None:
        """Run the controller's cycle on ``clock`` (``now_ns()``; its ``timebase`` names it)."""
        self._clock = clock
        self._now_ns = clock.now_ns
        self.timebase = getattr(clock, "timebase", "monotonic")

    @property
    def silent_for(self) -> float:
        """Seconds without a reply while packets go out (immediate: the controller's cycles)."""
        if not self.clocked:
            return self.missed * self.cycle
        return self._silence.seconds(self._now_ns())

    @property
    def link_lost(self) -> bool:
        return self.silent_for >= self.lost_after * (1 - 1e-9) and self.silent_for > 0

    @property
    def is_open(self) -> bool:
        return self._open

    @property
    def counters(self) -> dict[str, int]:
        """What the controller saw of the stream (see :meth:`dmpd.robot.simserver.SimServer.counters`)."""
        return stream_counters(self.clock, self.controller)

    def open(self) -> RobotState:
        """NULL through the codec; the reply's pose is held. RobotError if the controller does not answer."""
        if not self.connected:
            raise RobotError("open: no reply from the simulated controller (disconnected)")
        self._session = MxtSession(alarm_bit_top=self.controller.config.alarm_bit_top)
        self._probing = True
        if not self.clocked:
            self._silence.sent_ns = self.opened_sent_ns = self._now_ns()
            reply = self._exchange(self._session.null())
            if reply is None:
                raise RobotError(
                    "open: the simulated controller did not answer NULL (Mxt not running; reset it)"
                )
            state = self._session.hold_from(reply)
            state.arrival_ns = self.opened_sent_ns
        else:
            state = self._open_clocked()
        self._open = True
        self.missed = 0
        self._reply = None
        self._silence.unanswered_ns = 0
        return state

    def _open_clocked(self) -> RobotState:
        """One NULL, then the controller's cycles run (on the bound clock, advanced here if it is virtual)
        until it answers, at most a few cycles."""
        if self.clock is None:
            self.clock = ControllerClock(self.controller, self._now_ns())
        clock, now = self.clock, self._now_ns()
        self.opened_sent_ns = now
        clock.packet(self._session.null(), _SENDER, now)
        until = now + round(4 * self.clock.period_ns)
        t = now
        while t <= until:
            t = max(t, clock.next_event_ns())
            clock.advance(t)
            for due, reply, _ in clock.due(t):
                state = self._session.hold_from(reply)
                state.arrival_ns = due
                self._silence.last_arrival_ns = due
                self._settle(due)
                return state
            t += 1
        raise RobotError("open: the simulated controller did not answer NULL (Mxt not running; reset it)")

    def _settle(self, t_ns: int) -> None:
        """``open`` returns when the reply has arrived: the clock waits until ``t_ns`` (a virtual one
        jumps there)."""
        if self._clock is not None:
            self._clock.sleep_until(t_ns)
        else:
            time.sleep(max(0.0, (t_ns - time.monotonic_ns()) / 1e9))

    def probe(self) -> None:
        """One NULL (opens a closed session without waiting; the reply, read by ``receive``, sets what is
        held). Moves nothing."""
        if not self._open:
            self._session = MxtSession(alarm_bit_top=self.controller.config.alarm_bit_top)
            self._open = True
        self._transmit(self._session.null())
        self._probing = True

    def send(self, position: ArrayLike) -> None:
        """One MOVE (metres): taken at the controller's next boundary (immediate: one cycle, now)."""
        if not self._open or self._session.held is None:
            raise RobotError("send: the session is not open (call open() first)")
        self._transmit(self._session.move(position))
        self._probing = False

    def _exchange(self, data: bytes) -> bytes | None:
        reply = self.controller.exchange(data, _SENDER)
        if reply is not None and self.controller.faults.late > 0:
            return None  # sent after the PC stopped waiting for it: a missing reply
        return reply

    def _transmit(self, data: bytes) -> None:
        now = self._now_ns()
        self._silence.sent(now)
        if self.clocked:
            if self.connected:
                assert self.clock is not None
                self.clock.packet(data, _SENDER, now)
            return
        if self.connected:
            self._reply = self._exchange(data)
        else:
            self.controller.miss()  # the packet is lost on the way: the controller's cycle passes without it
            self._reply = None
        if self._reply is None:
            self.missed += 1

    def receive(self, wait: float = 0.0) -> RobotState | None:
        """The newest reply that has arrived since the last call, or None (``wait`` is not needed: the
        controller runs on the caller's clock)."""
        if not self._open:
            return None
        if self.clocked:
            reply, arrived = self._due()
        else:
            reply, arrived, self._reply = self._reply, self._silence.sent_ns, None
        if reply is None:
            return None
        try:
            state = self._session.hold_from(reply) if self._probing else self._session.parse(reply)
        except (codec.CodecError, RobotError) as exc:
            self.refused += 1
            self.refusal = f"not a reply to our monitors: {exc}"
            log.warning("dropped a reply: %s", exc)
            return None
        self.missed = 0
        state.arrival_ns = arrived
        self._silence.answered(arrived)
        latched = self.controller.alarm
        if state.alarm is not None and latched is not None and latched.code == state.alarm.code:
            state.alarm = latched  # same alarm, with the controller's detailed message
        return state

    def _due(self) -> tuple[bytes | None, int]:
        clock = self.clock
        assert clock is not None
        now = self._now_ns()
        clock.advance(now)
        newest: tuple[bytes | None, int] = (None, 0)
        caught, self._pending_replies = self._pending_replies, []
        for due, reply, _ in caught + clock.due(now):
            if self.connected and self.controller.faults.late == 0:
                newest = (reply, due)
        return newest

    def reset(self) -> None:
        """The operator resets the controller and starts its program again, now: the controller's cycles up
        to now run first (its clock is evaluated when it is next asked), then :meth:`SimController.reset`."""
        self._catch_up()
        self.controller.reset()

    def inject(self, **faults: object) -> None:
        """Inject faults now (:meth:`SimController.inject`), after the controller's cycles up to now."""
        self._catch_up()
        self.controller.inject(**faults)

    def _catch_up(self) -> None:
        if self.clock is not None:
            now = self._now_ns()
            self.clock.advance(now)
            self._pending_replies = self.clock.due(now)

    def disconnect(self) -> None:
        """Pull the cable: packets and replies are lost from now on (until :meth:`reconnect`)."""
        self.connected = False

    def reconnect(self) -> None:
        """Plug the cable back in."""
        self.connected = True

    def skip(self, cycles: int = 1) -> None:
        """Let ``cycles`` control cycles pass without sending (the PC was late; immediate controller)."""
        for _ in range(cycles):
            self.controller.miss()

    def close(self) -> None:
        """END; idempotent."""
        if not self._open:
            return
        self._open = False
        self._silence.unanswered_ns = 0
        if self.connected:
            if self.clocked:  # taken at the controller's next boundary: the program ends there
                clock = self.clock
                assert clock is not None
                now = self._now_ns()
                clock.packet(self._session.end(), _SENDER, now)
                clock.advance(clock.next_boundary_ns)
                clock.due(clock.next_event_ns() + round(4 * clock.period_ns))
            else:
                self.controller.exchange(self._session.end(), _SENDER)

    def __enter__(self) -> InProcessSim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
