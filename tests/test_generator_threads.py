"""Only the generator's loop thread runs real-time: Zenoh's threads (started when its session opens) and any
other thread of the generator process run at normal priority. Read from the running process' threads."""

from __future__ import annotations

import contextlib
import dataclasses
import os

import pytest

from dmpd.config import Config, GeneratorConfig, RobotConfig, ZenohConfig
from dmpd.generator import GeneratorProcess
from dmpd.generator.timing import configure_realtime

PRIORITY = 10


def _fifo_permitted() -> bool:
    """Whether this machine lets a process ask for SCHED_FIFO (root, CAP_SYS_NICE or RLIMIT_RTPRIO)."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(1) as pool:
        return not pool.apply(configure_realtime, (PRIORITY, None))


def _policies(pid: int) -> dict[int, int]:
    """Scheduling policy of every thread of ``pid`` (without the reset-on-fork flag)."""
    flag = getattr(os, "SCHED_RESET_ON_FORK", 0)
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(ProcessLookupError):  # a thread that just ended
            out[int(tid)] = os.sched_getscheduler(int(tid)) & ~flag
    return out


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="needs Linux /proc")
def test_only_the_loop_thread_is_sched_fifo(zenoh_pair, zenoh_endpoint) -> None:
    if not _fifo_permitted():
        pytest.skip("SCHED_FIFO is not permitted here, so no thread can be real-time")
    config = dataclasses.replace(
        Config(),
        zenoh=ZenohConfig(listen=(zenoh_endpoint,)),
        robot=RobotConfig(backend="sim"),
        generator=GeneratorConfig(priority=PRIORITY),
    )
    gp = GeneratorProcess(config)
    gp.start()
    try:
        conn = gp.connection
        for _ in range(3):  # a few status periods: every thread the running loop and Zenoh need exists
            while conn.poll(5) and conn.recv().get("op") != "status":
                pass
        policies = _policies(gp.pid)
    finally:
        gp.shutdown()
    fifo = [tid for tid, policy in policies.items() if policy == os.SCHED_FIFO]
    assert fifo == [gp.pid], policies  # the main thread, which runs the loop, and no other
    assert len(policies) > 1  # (Zenoh's threads are there, at normal priority)
    assert all(p == os.SCHED_OTHER for tid, p in policies.items() if tid != gp.pid), policies
