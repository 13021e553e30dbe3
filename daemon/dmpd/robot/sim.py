"""The simulated controller as an in-process :class:`~dmpd.robot.state.Backend` (no socket, deterministic).

Every packet goes through the MXT codec bytes exactly as over UDP, but the controller's clock advances one
cycle per exchanged packet, so a test runs as fast as the model computes. ``skip(n)`` lets n cycles pass
without a packet, as when the PC is late; ``disconnect()``/``reconnect()`` lose every packet meanwhile, as a
pulled cable does. Its time is the controller's: ``lost_after`` seconds are that many cycles of missing
replies, and a reply the controller sends late (``Faults.late``) is a missing one.
"""

from __future__ import annotations

import logging

from numpy.typing import ArrayLike

from . import codec
from .controller import SimConfig, SimController
from .session import MxtSession
from .state import RobotError, RobotState

log = logging.getLogger("dmpd.robot.sim")

_SENDER = "in-process"


class InProcessSim:
    """Backend around a :class:`SimController`; options are :class:`SimConfig` fields or ``controller=``.

    ``lost_after``: seconds of consecutive missing replies that make ``link_lost`` True (counted in the
    controller's cycles).
    """

    def __init__(
        self, controller: SimController | None = None, *, lost_after: float = 0.05, **options: object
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
        self.cycle = self.controller.config.cycle
        self.filter_ms = self.controller.config.filter_ms
        self.servo_lag = self.controller.config.servo_lag
        self.lost_after = float(lost_after)
        self.missed = 0
        self._session = MxtSession(alarm_bit_top=self.controller.config.alarm_bit_top)
        self._reply: bytes | None = None
        self._awaiting = False
        self._probing = False
        self._open = False
        self.connected = True

    @property
    def silent_for(self) -> float:
        """Seconds (controller cycles) since the first of the current run of missing replies."""
        return self.missed * self.cycle

    @property
    def link_lost(self) -> bool:
        return self.missed > 0 and self.silent_for >= self.lost_after * (1 - 1e-9)

    @property
    def is_open(self) -> bool:
        return self._open

    def open(self) -> RobotState:
        """NULL through the codec; the reply's pose is held. RobotError if the controller does not answer."""
        if not self.connected:
            raise RobotError("open: no reply from the simulated controller (disconnected)")
        self._session = MxtSession(alarm_bit_top=self.controller.config.alarm_bit_top)
        reply = self._exchange(self._session.null())
        if reply is None:
            raise RobotError("open: the simulated controller did not answer NULL (Mxt not running; reset it)")
        state = self._session.hold_from(reply)
        self._open = True
        self.missed = 0
        self._awaiting = False
        return state

    def probe(self) -> None:
        """One NULL (opens a closed session without waiting; the reply, read by ``receive``, sets what is
        held). Moves nothing."""
        if not self._open:
            self._session = MxtSession(alarm_bit_top=self.controller.config.alarm_bit_top)
            self._open = True
        self._transmit(self._session.null())
        self._probing = True

    def send(self, position: ArrayLike) -> None:
        """One MOVE (metres) exchanged with the controller: one cycle of its clock."""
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
        if self.connected:
            self._reply = self._exchange(data)
        else:
            self.controller.miss()  # the packet is lost on the way: the controller's cycle passes without it
            self._reply = None
        self._awaiting = True

    def receive(self) -> RobotState | None:
        """The reply to the last send, or None (counted towards ``link_lost``)."""
        if not self._awaiting:
            return None
        self._awaiting = False
        reply, self._reply = self._reply, None
        if reply is None:
            self.missed += 1
            return None
        try:
            state = self._session.hold_from(reply) if self._probing else self._session.parse(reply)
        except (codec.CodecError, RobotError) as exc:
            self.missed += 1
            log.warning("dropped a reply: %s", exc)
            return None
        self.missed = 0
        latched = self.controller.alarm
        if state.alarm is not None and latched is not None and latched.code == state.alarm.code:
            state.alarm = latched  # same alarm, with the controller's detailed message
        return state

    def disconnect(self) -> None:
        """Pull the cable: packets and replies are lost from now on (until :meth:`reconnect`)."""
        self.connected = False

    def reconnect(self) -> None:
        """Plug the cable back in."""
        self.connected = True

    def skip(self, cycles: int = 1) -> None:
        """Let ``cycles`` control cycles pass without sending (the PC was late)."""
        for _ in range(cycles):
            self.controller.miss()

    def close(self) -> None:
        """END; idempotent."""
        if not self._open:
            return
        self._open = False
        self._awaiting = False
        if self.connected:
            self.controller.exchange(self._session.end(), _SENDER)

    def __enter__(self) -> InProcessSim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
