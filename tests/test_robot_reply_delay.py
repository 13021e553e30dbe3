"""The reply delay L the cycle lock pairs replies with is measured right even when the session's first NULL
reaches the controller just after its cycle boundary (it then waits almost a whole cycle, and any latency on
top made the round trip longer than a cycle: L one too many)."""

from __future__ import annotations

import math
import time

from test_robot_udp import _ScriptedController

from dmpd.generator.lock import CycleLock
from dmpd.robot import MelfaDriver

CYCLE = 0.0071
LATENCY = 0.0006
"""s from the controller's boundary to its reply reaching the PC: a loaded PC or a network."""


class _Boundaries:
    """A controller's own clock for ``_ScriptedController.reply_wait``: each reply at its datagram's next
    cycle boundary plus ``LATENCY`` (no whole-cycle delay: L = 0), the clock set so that the first datagram
    arrives 0.1 ms after a boundary."""

    def __init__(self) -> None:
        self.epoch: float | None = None

    def __call__(self, arrived: float) -> None:
        if self.epoch is None:
            self.epoch = arrived - 0.0001  # a boundary passed a tenth of a millisecond ago
        boundary = self.epoch + math.ceil((arrived - self.epoch) / CYCLE) * CYCLE
        time.sleep(max(0.0, boundary + LATENCY - time.monotonic()))


def test_the_reply_delay_is_not_a_cycle_too_many_when_the_first_null_just_missed_a_boundary() -> None:
    fake = _ScriptedController()
    fake.reply_wait = _Boundaries()
    try:
        with MelfaDriver("127.0.0.1", fake.port, cycle=CYCLE) as driver:
            state = driver.open()
            lock = CycleLock(round(CYCLE * 1e9))
            lock.start(driver.opened_sent_ns, state.arrival_ns)
            rtt = (state.arrival_ns - driver.opened_sent_ns) / 1e9
            assert lock.delay_cycles == 0, f"round trip {rtt * 1e3:.2f} ms of a {CYCLE * 1e3:.2f} ms cycle"
    finally:
        fake.close()
