"""The simulated controller behaves like a real Mxt program (END ends it until it is restarted; a looping
mode on request) and injects faults on request; over UDP with the MELFA driver."""

from __future__ import annotations

import select
import subprocess
import sys
from collections.abc import Iterator

import numpy as np
import pytest

from dmpd.robot import MelfaDriver, RobotError
from dmpd.robot.controller import parse_faults
from dmpd.robot.simserver import SimServer, main

WAIT = 0.1
"""How long a test waits for a reply (``receive(WAIT)``): the simulator answers at its next cycle boundary
and its thread shares this (loaded) process."""


SIM_LAG2 = ["--fault", "lag=2", "--reply", "immediate"]


@pytest.fixture
def server() -> Iterator[SimServer]:
    with SimServer(alarm_bit_top=900, timeout_cycles=-1) as srv:
        yield srv


def _driver(srv: SimServer, **options: object) -> MelfaDriver:
    return MelfaDriver("127.0.0.1", srv.port, alarm_bit_top=900, open_timeout=0.3, **options)


def test_end_ends_the_program_until_it_is_restarted(server: SimServer) -> None:
    with _driver(server) as d:
        d.open()
    assert not server.controller.active
    with pytest.raises(RobotError, match="no MXT reply"):
        _driver(server).open()
    server.reset()  # the operator starts the program again
    with _driver(server) as d:
        assert d.open().alarm is None


def test_the_looping_program_takes_the_next_session_after_end() -> None:
    with SimServer(loop_after_end=True, timeout_cycles=-1) as srv:
        for _ in range(2):
            with _driver(srv) as d:
                assert d.open().alarm is None


def test_lag_executes_the_commands_n_cycles_late() -> None:
    # one cycle per packet (reply immediate): on its own clock a cycle this loaded test process missed would
    # execute the held command once more and shift the lag line by a packet (as a real controller does)
    with SimServer(alarm_bit_top=900, timeout_cycles=-1, reply="immediate") as server:
        server.inject(lag=3)
        with _driver(server) as d:
            start = d.open().position
            sent = [start + np.array([0.0002 * k, 0.0, 0.0]) for k in range(1, 9)]
            monitor = []
            for p in sent:
                d.send(p)
                monitor.append(d.receive(WAIT).position)
    np.testing.assert_allclose(monitor[3:], sent[:-3], atol=2e-6)  # the command of 3 cycles before


def test_freeze_stops_the_arm_and_the_replies_say_nothing(server: SimServer) -> None:
    with _driver(server) as d:
        start = d.open().position
        server.inject(freeze=True)
        for k in range(1, 6):
            d.send(start + np.array([0.0002 * k, 0.0, 0.0]))
            state = d.receive(WAIT)
            assert state is not None and state.alarm is None
            np.testing.assert_allclose(state.feedback_pose[:3], start, atol=2e-6)


def test_drop_every_kth_reply(server: SimServer) -> None:
    server.inject(drop_every=3)
    with _driver(server) as d:
        start = d.open().position  # its two NULLs' replies are the first two (the second NULL measures the
        # reply delay, half a cycle after the first reply)
        answered = []
        for _ in range(6):
            d.send(start)
            answered.append(d.receive(WAIT) is not None)
    assert answered == [False, True, True, False, True, True]


def test_a_late_reply_is_taken_when_it_comes_and_a_newer_one_supersedes_it(server: SimServer) -> None:
    with _driver(server) as d:
        start = d.open().position
        server.inject(late=1.5 * WAIT)
        d.send(start)
        assert d.receive(WAIT) is None
        server.clear_faults()
        assert server.pending_late == 1
        assert select.select([d._sock], [], [], 5)[0]  # the late reply arrives (after the wait was over)
        late = d.receive()
        assert late is not None  # late, not lost
        d.send(start)
        newer = d.receive(WAIT)
        assert newer is not None and newer.ccount > late.ccount and d.late_replies == 0


def test_an_injected_alarm_is_reported_on_the_mapped_bits(server: SimServer) -> None:
    with _driver(server) as d:
        start = d.open().position
        server.inject(alarm="out_of_reach")
        d.send(start)
        assert d.receive(WAIT).alarm.code == "out_of_reach"


@pytest.mark.parametrize(
    ("spec", "named"),
    [("lag=x", "lag"), ("wobble=1", "wobble"), ("drop_every=-1", "drop_every"), ("late=99", "late")],
)
def test_a_bad_fault_is_refused_naming_it(spec: str, named: str, capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--port", "0", "--fault", spec])
    assert e.value.code == 2 and named in capsys.readouterr().err
    with pytest.raises(ValueError, match=named):
        SimServer(timeout_cycles=-1).inject(**parse_faults(spec))


def test_the_program_loops_with_loop_and_injects_faults_from_the_command_line() -> None:
    proc = subprocess.Popen(
        # --reply immediate: one cycle per packet, so that a cycle missed by this test does not shift the lag
        [sys.executable, "-m", "dmpd.robot.simserver", "--port", "0", "--loop", *SIM_LAG2],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        port = int(proc.stdout.readline().rsplit(":", 1)[1])
        for _ in range(2):  # --loop: a second session without a restart
            with MelfaDriver("127.0.0.1", port) as d:
                start = d.open().position
                sent = [start + np.array([0.0, 0.0002 * k, 0.0]) for k in range(1, 5)]
                monitor = []
                for p in sent:
                    d.send(p)
                    monitor.append(d.receive(WAIT).position)
                np.testing.assert_allclose(monitor[2:], sent[:-2], atol=2e-6)  # --fault lag=2
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
