"""The robot backend contract: state, alarms, errors and the :class:`Backend` protocol (SI units).

Everything here is in metres, seconds and radians in the robot base frame; millimetres exist only inside the
MXT codec and the controller model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

ALARM_NUMBERS = {"speed_exceed": 1, "out_of_reach": 2, "joint_range": 3, "comm_timeout": 4}
"""Alarm code -> the number the simulated controller puts on its alarm output signals (IoData)."""


class RobotError(RuntimeError):
    """The robot backend cannot do what was asked (no controller, socket error, session not open)."""


@dataclass(frozen=True)
class Alarm:
    """A controller alarm: a short ``code`` (a key of ALARM_NUMBERS, or ``alarm_<n>``) and a message."""

    code: str
    message: str

    @property
    def number(self) -> int:
        """The alarm's signal number (0 if it has none)."""
        return ALARM_NUMBERS.get(self.code, 0)

    @classmethod
    def from_number(cls, number: int) -> Alarm:
        """The alarm a controller reported by number on its alarm output signals."""
        for code, value in ALARM_NUMBERS.items():
            if value == number:
                return cls(code, f"controller reports {code.replace('_', ' ')} (alarm {number})")
        return cls(f"alarm_{number}", f"controller reports alarm {number}")

    def __str__(self) -> str:
        return f"{self.code}: {self.message}"


@dataclass
class RobotState:
    """One reply of the controller, in SI units.

    ``pose``, ``filtered_pose`` and ``feedback_pose`` are (6,) arrays x, y, z (m), a, b, c (rad): the command
    the controller holds, the command after its Mxt filter, and the pose from the encoders. ``joints`` (6,)
    rad are the servo command joints. ``tcount`` counts missed communication cycles, ``ccount`` is the
    communication counter of the reply, ``alarm`` is None or the latched alarm. ``arrival_ns``: when the
    reply arrived, in the backend's clock (CLOCK_MONOTONIC from the kernel's stamp over UDP, the loop's
    clock in-process), set by the backend. ``io_word``: the 16 signal bits the reply carries (IoData: the
    alarm outputs from ``alarm_bit_top`` when they are asked for, else 0). ``datagram``: the reply's 196 bytes
    as they came (the run record copies them whole and decodes them off the cycle).
    """

    pose: np.ndarray
    filtered_pose: np.ndarray
    feedback_pose: np.ndarray
    joints: np.ndarray
    tcount: int
    ccount: int
    alarm: Alarm | None = None
    arrival_ns: int = 0
    io_word: int = 0
    datagram: bytes = b""

    @property
    def position(self) -> np.ndarray:
        """x, y, z of the command pose in metres."""
        return self.pose[:3]


class LinkSilence:
    """How long a link has been silent, for both backends: from the newest reply's arrival while a packet
    sent after it is unanswered; counted from a cycle before the first such packet when the sending paused
    (the controller had nothing to answer meanwhile). Times in ns of the backend's clock."""

    __slots__ = ("cycle_ns", "last_arrival_ns", "sent_ns", "unanswered_ns")

    def __init__(self, cycle_ns: int) -> None:
        self.cycle_ns = cycle_ns
        self.sent_ns = 0  # the newest packet's send time
        self.unanswered_ns = 0  # the first packet sent after the newest reply (0: none outstanding)
        self.last_arrival_ns = 0

    def sent(self, t_ns: int) -> None:
        self.sent_ns = t_ns
        if not self.unanswered_ns:
            self.unanswered_ns = t_ns

    def answered(self, arrival_ns: int) -> None:
        """A reply arrived at ``arrival_ns``: packets sent after it are the unanswered ones."""
        self.last_arrival_ns = arrival_ns
        self.unanswered_ns = self.sent_ns if self.sent_ns > arrival_ns else 0

    def seconds(self, now_ns: int) -> float:
        if not self.unanswered_ns:
            return 0.0
        since = max(self.last_arrival_ns, self.unanswered_ns - self.cycle_ns)
        return max(0.0, (now_ns - since) / 1e9)


@runtime_checkable
class Backend(Protocol):
    """What the generator drives: the MELFA UDP driver or the simulated controller, interchangeably.

    ``open()`` starts the session (MXT NULL) and returns the current state (``opened_sent_ns``: when the NULL
    it answers went out); ``send(position)`` sends one MOVE with an absolute x, y, z in metres (orientation
    held from ``open()``); ``probe()`` sends one NULL (opening a closed session first; its reply sets what is
    held), so a session is re-established one NULL per cycle; ``receive(wait)`` never waits for a reply by
    default: it returns the newest reply that has arrived since the last call (a controller answers at its
    own cycle, a cycle or two after the packet), or None, waiting at most ``wait`` seconds for one when none
    has (a loop on a virtual clock, which outruns the controller, waits; the real-time loop does not).
    ``link_lost`` is True once no reply has arrived for ``lost_after`` seconds while packets went out
    (``silent_for``); ``refused`` counts datagrams that arrived but were not taken as replies, ``refusal``
    says why the last one was not; ``close()`` ends the session (END) and is idempotent.

    ``timebase`` names the clock of ``RobotState.arrival_ns`` and ``opened_sent_ns``: "monotonic" over UDP,
    the loop's clock in-process after ``bind_clock(clock)``. The generator locks its cycle onto the replies
    (:mod:`dmpd.generator.lock`) only where that is its own clock.

    ``filter_ms`` and ``servo_lag`` are what the controller is configured to do to the commands (the Mxt
    filter's time constant, the encoders' first-order lag behind the filtered command): the generator's model
    of a healthy arm, against which the replies are compared, until the replies identify the arm's own
    (:mod:`dmpd.robot.identify`).
    """

    cycle: float
    lost_after: float
    filter_ms: float
    servo_lag: float
    timebase: str
    opened_sent_ns: int
    refused: int
    refusal: str | None

    @property
    def link_lost(self) -> bool: ...

    @property
    def silent_for(self) -> float: ...

    @property
    def is_open(self) -> bool: ...

    def bind_clock(self, clock: Any) -> None: ...

    def open(self) -> RobotState: ...

    def probe(self) -> None: ...

    def send(self, position: ArrayLike) -> None: ...

    def receive(self, wait: float = 0.0) -> RobotState | None: ...

    def close(self) -> None: ...
