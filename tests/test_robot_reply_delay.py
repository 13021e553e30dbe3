"""The reply delay L the cycle lock pairs replies with is measured right even when the session's first NULL
reaches the controller just after its cycle boundary (it then waits almost a whole cycle, and any latency on
top made the round trip longer than a cycle: L one too many)."""

from __future__ import annotations

import math
import socket
import threading
import time

from dmpd.generator.lock import CycleLock
from dmpd.robot import MelfaDriver, SimController

CYCLE = 0.0071
LATENCY = 0.0006
"""s from the controller's boundary to its reply reaching the PC: a loaded PC or a network."""


class _BoundaryController:
    """A controller on its own clock over UDP, answering at its next cycle boundary plus ``LATENCY`` (no
    whole-cycle delay: L = 0), whose clock is set so that the first datagram arrives 0.1 ms after a
    boundary."""

    def __init__(self) -> None:
        self.controller = SimController()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.epoch: float | None = None
        self.running = True
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while self.running:
            try:
                data, sender = self.sock.recvfrom(2048)
            except TimeoutError:
                continue
            now = time.monotonic()
            if self.epoch is None:
                self.epoch = now - 0.0001  # a boundary passed a tenth of a millisecond ago
            boundary = self.epoch + math.ceil((now - self.epoch) / CYCLE) * CYCLE
            reply = self.controller.exchange(data, sender)
            time.sleep(max(0.0, boundary + LATENCY - time.monotonic()))
            if reply is not None:
                self.sock.sendto(reply, sender)

    def close(self) -> None:
        self.running = False
        self.thread.join()
        self.sock.close()


def test_the_reply_delay_is_not_a_cycle_too_many_when_the_first_null_just_missed_a_boundary() -> None:
    fake = _BoundaryController()
    try:
        with MelfaDriver("127.0.0.1", fake.port, cycle=CYCLE) as driver:
            state = driver.open()
            lock = CycleLock(round(CYCLE * 1e9))
            lock.start(driver.opened_sent_ns, state.arrival_ns)
            rtt = (state.arrival_ns - driver.opened_sent_ns) / 1e9
            assert lock.delay_cycles == 0, f"round trip {rtt * 1e3:.2f} ms of a {CYCLE * 1e3:.2f} ms cycle"
    finally:
        fake.close()
