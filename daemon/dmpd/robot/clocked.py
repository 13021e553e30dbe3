"""A simulated controller on its own clock: when it takes a packet and when it answers (pure, no I/O).

A real MELFA controller runs its own control cycle T (7.11 ms on CR750/CR751, CR800-Q and CRn-500 with H7
software, 3.5 ms on CR800-R/D) and does not wait for the PC. Its clock and the PC's are independent and drift
apart (quartz tolerances of a few hundred ppm). Per cycle j, ending at the boundary ``B_j = t0 + (j + phase)
T (1 + drift)``:

* of the packets that arrived during the cycle, ``(B_{j-1}, B_j]``, the **latest wins**: it is the command of
  the cycle; earlier ones are overwritten unanswered (counted in ``doubles``);
* a cycle without a packet holds the last command (counted in ``empty`` once the client moves; the Mxt
  line's timeout counts it from Mxt's start, see :meth:`SimController.miss`);
* the controller steps its model one cycle and answers the packet it took **at the boundary**, plus
  ``reply_delay`` whole cycles (0 to 2: a controller, a switch or a network that answers later).

``reply="immediate"`` is the model of the earlier simulator and of unit tests: no clock of its own, one model
cycle per packet, answered at once, so that the PC's clock is the controller's. With ``reply="boundary"``
(the default of :class:`~dmpd.robot.controller.SimConfig`) the PC must lock onto the controller's clock, as
it must on a real one.

:class:`ControllerClock` is driven from outside with times in nanoseconds of any monotonic clock (the UDP
server's CLOCK_MONOTONIC, or a test's virtual clock): ``packet(data, sender, t)`` when a datagram arrives,
``advance(t)`` to run every boundary up to ``t``, ``next_event_ns()`` to know when to call ``advance`` next.
Replies come back as ``(due_ns, reply, sender)``, due at or after their boundary.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Hashable

from .codec import Command, Packet, Pose
from .controller import SimController

EVENTS = 1000
"""Doubles and empty cycles whose cycle number is kept (``ControllerClock.events``)."""
REPLY_MODES = ("boundary", "immediate")
"""``SimConfig.reply``: on the controller's own clock, answered at the boundary; or one model cycle per
packet, answered at once (the PC's clock)."""


class ControllerClock:
    """The cycle of a :class:`SimController` in time (see the module docstring).

    ``t0_ns``: the controller's time origin (its program starting Mxt); the first boundary is at
    ``t0 + phase T'`` with ``T' = cycle (1 + drift)`` (``phase`` in [0, 1), both from the SimConfig).
    """

    def __init__(self, controller: SimController, t0_ns: int) -> None:
        cfg = controller.config
        self.controller = controller
        self.period_ns = cfg.cycle * (1.0 + cfg.drift) * 1e9
        self.delay_ns = round(cfg.reply_delay * self.period_ns)
        self._t0 = t0_ns + cfg.phase * self.period_ns
        self._j = 0  # the next boundary to run is B_j
        self._pending: tuple[Packet, Hashable] | None = None
        self._out: deque[tuple[int, bytes, Hashable]] = deque()
        self.doubles = 0
        """Packets overwritten by a later one in the same cycle (never taken, never answered)."""
        self.empty = 0
        """Cycles without a packet while the client moves."""
        self.taken = 0
        """Packets taken (one per cycle at most)."""
        self.longest_gap = 0
        """The longest run of empty cycles while the client moved."""
        self._gap = 0
        self.arrived_mm: list[tuple[float, float, float]] = []
        """Every MOVE position that arrived (mm), taken or overwritten: what the PC sent (``record``)."""
        self.events: list[tuple[int, str]] = []
        """(cycle, "double" or "empty") of the first ``EVENTS`` of them: when in the session they came."""

    @property
    def next_boundary_ns(self) -> int:
        return round(self._t0 + self._j * self.period_ns)

    def packet(self, data: bytes, sender: Hashable, t_ns: int) -> None:
        """A datagram arrived at ``t_ns``: it is the candidate of the cycle it arrived in."""
        self.advance(t_ns)  # boundaries up to now first: the packet belongs to the cycle now running
        packet = self.controller.admits(data, sender)
        if packet is None:
            return
        if self.controller.record and packet.command == Command.MOVE and isinstance(packet.dat, Pose):
            self.arrived_mm.append((packet.dat.x, packet.dat.y, packet.dat.z))
        if self._pending is not None:
            self.doubles += 1
            self._note("double")
        self._pending = (packet, sender)

    def advance(self, t_ns: int) -> None:
        """Run every boundary at or before ``t_ns``: take the cycle's packet (or none), step, answer."""
        ctl = self.controller
        while self.next_boundary_ns <= t_ns:
            boundary = self.next_boundary_ns
            self._j += 1
            pending, self._pending = self._pending, None
            if pending is None:
                if ctl.active and ctl.moving:
                    self.empty += 1
                    self._note("empty")
                    self._gap += 1
                    self.longest_gap = max(self.longest_gap, self._gap)
                ctl.miss()
                continue
            self._gap = 0
            self.taken += 1
            reply = ctl.take(pending[0], pending[1])
            if reply is not None:
                self._out.append((boundary + self.delay_ns, reply, pending[1]))

    def _note(self, kind: str) -> None:
        if len(self.events) < EVENTS:
            self.events.append((self._j, kind))

    def due(self, t_ns: int) -> list[tuple[int, bytes, Hashable]]:
        """The replies due at or before ``t_ns`` (after ``advance(t_ns)``), oldest first, removed."""
        out = self._out
        ready = []
        while out and out[0][0] <= t_ns:
            ready.append(out.popleft())
        return ready

    def next_event_ns(self) -> int:
        """When something happens next: the next boundary, or an earlier reply falling due."""
        nxt = self.next_boundary_ns
        if self._out and self._out[0][0] < nxt:
            return self._out[0][0]
        return nxt

    def counters(self) -> dict[str, int]:
        """What the controller saw of the PC's stream: taken, doubles, empty, longest_gap (cycles), and the
        cycle of the last double or empty cycle (``last_event_cycle``, -1: none)."""
        return {
            "taken": self.taken,
            "doubles": self.doubles,
            "empty": self.empty,
            "longest_gap": self.longest_gap,
            "cycles": self._j,
            "last_event_cycle": self.events[-1][0] if self.events else -1,
        }


def stream_counters(clock: ControllerClock | None, controller: SimController) -> dict[str, int]:
    """:meth:`ControllerClock.counters` and the controller's TCount; zeros for an immediate controller (it
    has no cycle of its own), which counts TCount only."""
    counts = (
        clock.counters()
        if clock is not None
        else {"taken": 0, "doubles": 0, "empty": 0, "longest_gap": 0, "cycles": 0, "last_event_cycle": -1}
    )
    counts["tcount"] = controller.tcount
    return counts
