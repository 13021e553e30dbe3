"""The simulated controller as an in-process :class:`~dmpd.robot.state.Backend` (no socket, deterministic).

Every packet goes through the MXT codec bytes exactly as over UDP, but the controller's clock advances one
cycle per exchanged packet, so a test runs as fast as the model computes. ``skip(n)`` lets n cycles pass
without a packet, as when the PC is late.
"""

from __future__ import annotations

import logging

from numpy.typing import ArrayLike

from . import codec
from .controller import DEFAULT_ALARM_BIT_TOP, SimConfig, SimController
from .session import MxtSession
from .state import RobotError, RobotState

log = logging.getLogger("dmpd.robot.sim")

_SENDER = "in-process"


class InProcessSim:
    """Backend around a :class:`SimController`; options are :class:`SimConfig` fields or ``controller=``.

    ``lost_after``: consecutive missing replies that make ``link_lost`` True.
    """

    def __init__(
        self, controller: SimController | None = None, *, lost_after: int = 3, **options: object
    ) -> None:
        if not isinstance(lost_after, int) or lost_after < 1:
            raise ValueError(f"lost_after: must be an integer >= 1, got {lost_after!r}")
        if controller is not None and options:
            raise ValueError("InProcessSim: give either a controller or SimConfig options, not both")
        self.controller = controller if controller is not None else SimController(SimConfig(**options))  # type: ignore[arg-type]
        self.cycle = self.controller.config.cycle
        self.lost_after = lost_after
        self.missed = 0
        self._session = MxtSession(alarm_bit_top=self.controller.config.alarm_bit_top)
        self._reply: bytes | None = None
        self._awaiting = False
        self._open = False

    @property
    def link_lost(self) -> bool:
        return self.missed >= self.lost_after

    def open(self) -> RobotState:
        self._session = MxtSession(alarm_bit_top=self.controller.config.alarm_bit_top)
        reply = self.controller.exchange(self._session.null(), _SENDER)
        if reply is None:
            raise RobotError("open: the simulated controller did not answer NULL (Mxt not running; reset it)")
        state = self._session.hold_from(reply)
        self._open = True
        self.missed = 0
        self._awaiting = False
        return state

    def send(self, position: ArrayLike) -> None:
        if not self._open:
            raise RobotError("send: the session is not open (call open() first)")
        data = self._session.move(position)
        self._reply = self.controller.exchange(data, _SENDER)
        self._awaiting = True

    def receive(self) -> RobotState | None:
        if not self._awaiting:
            return None
        self._awaiting = False
        reply, self._reply = self._reply, None
        if reply is None:
            self.missed += 1
            return None
        try:
            state = self._session.parse(reply)
        except codec.CodecError as exc:
            self.missed += 1
            log.warning("dropped a reply: %s", exc)
            return None
        self.missed = 0
        latched = self.controller.alarm
        if state.alarm is not None and latched is not None and latched.code == state.alarm.code:
            state.alarm = latched  # same alarm, with the controller's detailed message
        return state

    def skip(self, cycles: int = 1) -> None:
        """Let ``cycles`` control cycles pass without sending (the PC was late)."""
        for _ in range(cycles):
            self.controller.miss()

    def close(self) -> None:
        if not self._open:
            return
        self._open = False
        self.controller.exchange(self._session.end(), _SENDER)

    def __enter__(self) -> InProcessSim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["DEFAULT_ALARM_BIT_TOP", "InProcessSim"]
