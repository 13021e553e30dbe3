"""The UDP driver and the simulated controller over loopback: session, alarms, TCount, lost link, garbage."""

import logging
import socket
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from dmpd.robot import MelfaDriver, RobotError, SimController, codec
from dmpd.robot.codec import Command, Monitor, Packet
from dmpd.robot.simserver import SimServer

ALARM_BITS = 900
REPLY_WAIT = 0.1
"""How long a test waits for a reply (``receive(wait)``): the simulator answers at its next cycle boundary,
and its thread shares this process (and a loaded machine)."""


@pytest.fixture
def server() -> Iterator[SimServer]:
    # timeout_cycles=-1: a stall of the test process must not end Mxt (the timeout has its own test)
    with SimServer(alarm_bit_top=ALARM_BITS, timeout_cycles=-1) as srv:
        yield srv


def _driver(port: int, **options: object) -> MelfaDriver:
    return MelfaDriver("127.0.0.1", port, alarm_bit_top=ALARM_BITS, **options)


def _wait_for(condition: Callable[[], bool], timeout: float = 5.0) -> bool:
    give_up = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > give_up:
            return False
        time.sleep(0.001)
    return True


def _exchange(driver: MelfaDriver, position: np.ndarray):
    driver.send(position)
    return driver.receive(REPLY_WAIT)


def test_session_pose_follows_commands(server: SimServer, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="dmpd.robot")
    driver = _driver(server.port)
    opened = driver.open()
    start = opened.position.copy()
    assert server.controller.client == ("127.0.0.1", driver.local_address[1])
    step = np.array([0.0003, 0.0002, -0.0002])
    behind = []
    for k in range(1, 151):
        state = _exchange(driver, start + k * step)
        assert state is not None and state.alarm is None
        # The reply carries no echo of the command it answers (CCount is the controller's own counter):
        # on a loaded machine the simulator thread may answer the previous command late, so the reply
        # is this cycle's command or, rarely, one of the last few.
        lag = [j for j in range(4) if np.allclose(state.position, start + (k - j) * step, atol=2e-6)]
        assert lag, f"cycle {k}: reply {state.position} matches none of the last commands"
        behind.append(lag[0])
    assert sum(behind) <= 15  # almost every reply answers its own command
    target = start + 150 * step
    for _ in range(60):
        state = _exchange(driver, target)
    np.testing.assert_allclose(state.feedback_pose[:3], target, atol=1e-5)
    np.testing.assert_array_equal(state.pose[3:], opened.pose[3:])  # orientation held from open()
    assert len(server.controller.received) == 210
    driver.close()
    driver.close()
    assert server.controller.client is None  # END released the controller
    assert "session ended" in caplog.text


def test_jump_raises_speed_exceed_reported_by_driver(server: SimServer) -> None:
    with _driver(server.port) as driver:
        start = driver.open().position.copy()
        state = _exchange(driver, start + np.array([0.0, 0.08, 0.0]))
        assert state.alarm is not None and state.alarm.code == "speed_exceed"
        # the error stopped the robot program: nothing answers until the operator resets it
        assert _exchange(driver, start) is None and _exchange(driver, start) is None
    server.reset()
    with _driver(server.port) as driver:
        assert driver.open().alarm is None


def test_skipped_cycles_increment_tcount(server: SimServer) -> None:
    with _driver(server.port) as driver:
        start = driver.open().position
        for _ in range(3):
            _exchange(driver, start)
        cycle = server.controller.config.cycle
        time.sleep(5 * cycle)  # the PC is late by several cycles: this is the behaviour under test
        state = _exchange(driver, start)
        assert state is not None and 1 <= state.tcount <= 20


def test_communication_timeout_ends_mxt(caplog: pytest.LogCaptureFixture) -> None:
    with (
        SimServer(alarm_bit_top=ALARM_BITS, timeout_cycles=3) as srv,
        _driver(srv.port, lost_after=1.5 * 0.8 * REPLY_WAIT) as driver,  # seconds: 2 unanswered waits
    ):
        start = driver.open().position
        _exchange(driver, start)
        assert _wait_for(lambda: srv.controller.alarm is not None)
        assert srv.controller.alarm.code == "comm_timeout"
        assert _exchange(driver, start) is None and _exchange(driver, start) is None
        assert driver.link_lost
        assert "comm_timeout" in caplog.text


def test_stopped_simulator_is_a_lost_link_within_lost_after(server: SimServer) -> None:
    lost_after = 0.05
    driver = _driver(server.port, lost_after=lost_after)
    start = driver.open().position
    reply = _exchange(driver, start)
    assert reply is not None
    answered = reply.arrival_ns / 1e9  # the kernel's stamp, on CLOCK_MONOTONIC
    server.stop()
    while not driver.link_lost:
        driver.send(start)
        assert driver.receive(0.005) is None
        assert time.monotonic() - answered < lost_after + 0.5
    assert time.monotonic() - answered >= lost_after  # not before lost_after without a reply
    assert driver.silent_for >= lost_after
    driver.close()


def test_open_without_controller_raises() -> None:
    free = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    free.bind(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()
    with pytest.raises(RobotError, match="no MXT reply"):
        _driver(port, open_timeout=0.05).open()


def test_garbage_to_simulator_is_dropped(server: SimServer, caplog: pytest.LogCaptureFixture) -> None:
    with _driver(server.port) as driver:
        start = driver.open().position
        rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rogue.bind(("127.0.0.1", 0))
        rogue.sendto(b"hello", server.address)  # short
        rogue.sendto(bytes(300), server.address)  # long
        bad_type = bytearray(196)
        bad_type[4] = 77  # RecvType 77
        rogue.sendto(bytes(bad_type), server.address)
        rogue.sendto(codec.encode(Packet(command=Command.NULL), reply=False), server.address)  # foreign
        rogue.close()
        state = _exchange(driver, start)  # answered after the rogue datagrams (one socket, in order)
        assert state is not None and state.alarm is None
    assert server.controller.dropped_malformed == 3
    assert server.controller.dropped_foreign == 1
    assert caplog.text.count("dropped a datagram") == 3
    assert "the session belongs to" in caplog.text


class _ScriptedController:
    """A SimController on a plain UDP socket that sends scripted datagrams around each reply; ``reply_wait``
    (if set) is called with each datagram's arrival (time.monotonic) before its reply goes out."""

    def __init__(self) -> None:
        self.controller = SimController()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.before_reply: list[bytes] = []
        self.after_reply: list[bytes] = []
        self.served = threading.Event()
        self.reply_wait: Callable[[float], None] | None = None
        self.running = True
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while self.running:
            try:
                data, sender = self.sock.recvfrom(2048)
            except TimeoutError:
                continue
            arrived = time.monotonic()
            before, self.before_reply = self.before_reply, []
            after, self.after_reply = self.after_reply, []
            reply = self.controller.exchange(data, sender)
            if self.reply_wait is not None:
                self.reply_wait(arrived)
            for extra in before:
                self.sock.sendto(extra, sender)
            if reply is not None:
                self.sock.sendto(reply, sender)
            for extra in after:
                self.sock.sendto(extra, sender)
            self.served.set()

    def close(self) -> None:
        self.running = False
        self.thread.join()
        self.sock.close()


def _reply(dat3: codec.Slot, recv_type3: int) -> bytes:
    pose = codec.Pose(0, 0, 0, 0, 0, 0)
    packet = Packet(
        command=Command.MOVE,
        recv_type=Monitor.POSE,
        dat=pose,
        recv_type1=Monitor.FPOSE,
        dat1=pose,
        recv_type2=Monitor.FB_POSE,
        dat2=pose,
        recv_type3=recv_type3,
        dat3=dat3,
    )
    return codec.encode(packet, reply=True)


def test_garbage_to_driver_is_dropped(caplog: pytest.LogCaptureFixture) -> None:
    fake = _ScriptedController()
    try:
        with MelfaDriver("127.0.0.1", fake.port, cycle=REPLY_WAIT) as driver:
            start = driver.open().position
            rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            rogue.sendto(bytes(196), ("127.0.0.1", driver.local_address[1]))  # right size, wrong sender
            rogue.close()
            not_our_monitors = _reply(codec.Pulse(0, 0, 0, 0, 0, 0), Monitor.PULSE)  # dat3 is not JOINT
            fake.before_reply = [b"\x01\x02", bytes(500), not_our_monitors]
            state = _exchange(driver, start)
            assert state is not None and state.alarm is None  # the real reply still gets through
            np.testing.assert_allclose(state.position, start, atol=1e-6)
            assert (driver.dropped_foreign, driver.dropped_malformed, driver.late_replies) == (1, 3, 0)
            assert driver.refused == 4 and "JOINT" in driver.refusal
            # a reply older (by CCount) than one already taken, arriving after it, is dropped as late
            fake.served.clear()
            fake.after_reply = [_reply(codec.Joint(0, 0, 0, 0, 0, 0), Monitor.JOINT)]
            assert _exchange(driver, start) is not None
            assert fake.served.wait(5.0)
            state = _exchange(driver, start)
            np.testing.assert_allclose(state.position, start, atol=1e-6)  # not the duplicate's zeros
            assert driver.late_replies == 1
    finally:
        fake.close()
    assert "shorter than a 196-byte" in caplog.text and "reading the first 196" in caplog.text
    assert "not the controller" in caplog.text and "expected a JOINT slot" in caplog.text
