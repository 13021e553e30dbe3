"""The stream to the controller never stops while the arm moves: not when dmpd stops reading its generator's
pipe (``kill -STOP`` of dmpd), not when its process group gets a hangup (the terminal of ``dmpd ... &``
closing). dmpd with the MELFA driver over UDP to the simulated controller in this process; judged from what
the controller received and reports (no comm_timeout alarm, a stream that ends at rest on the goal)."""

from __future__ import annotations

import json
import os
import queue
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
from arm_helpers import assert_within_limits
from conftest import free_port
from daemon_helpers import DaemonProcess, motion, write_config

from dmpd.robot.simserver import SimServer
from dmpd.store import MotionStore

DT = 0.0071
STOP_SECONDS = float(os.environ.get("DMPD_TEST_STOP_SECONDS", "30"))
"""How long dmpd is stopped (the issue's 30 s: its pipe filled in ~20 s; shorten by the environment)."""
PIPE_FILLS = 20.0
"""Seconds of statuses that fill the pipe's socket (4 a second): a stop this long must show a backlog."""
ON_GOAL = 1e-3
"""The stream ends within this of the goal (m): the play ran to its end (the landing is micrometres)."""


def _start(tmp: Path, server: SimServer, new_session: bool = False) -> tuple[DaemonProcess, Any]:
    m, demo = motion("wave", duration=1.0)
    MotionStore(tmp / "motions").save(m, [demo])
    port = free_port()
    # lost_after: the simulator is a thread of this busy test process (a stall of its is not what this is
    # about; the stream is judged at the controller). 0.25 s was too short on a VM losing CPU to others
    robot = {"backend": "melfa", "port": server.port, "lost_after": 1.0}
    config = write_config(tmp, port, robot=robot)
    d = DaemonProcess(config, port, new_session=new_session)
    try:
        d.connect()
        d.wait_generator()
    except BaseException:
        d.stop()
        raise
    return d, m


def _playing_past(d: DaemonProcess, progress: float, **play: Any) -> str:
    """Play ``wave`` and return its run id once its phase is past ``progress``."""
    assert d.session is not None
    states: queue.Queue[dict[str, Any]] = queue.Queue()
    sub = d.session.declare_subscriber("dmp/state", lambda s: states.put(json.loads(s.payload.to_bytes())))
    try:
        ok, r = d.get("dmp/play", {"motion": "wave", **play})
        assert ok, r
        deadline = time.monotonic() + 20.0
        while not ((s := states.get(timeout=20))["mode"] == "PLAYING" and s["progress"] > progress):
            # a play that faulted keeps publishing states: fail with its state, not at the suite's timeout
            assert time.monotonic() < deadline and s["mode"] != "FAULT", s
    finally:
        sub.undeclare()
    return r["run_id"]


def _assert_unbroken_to_rest(server: SimServer, since: int, goal: Any) -> np.ndarray:
    """The controller is still in Mxt with no alarm (no comm_timeout: no 20 cycles without a packet), and the
    stream from ``since`` on keeps the limits and ends at rest on ``goal``."""
    ctl = server.controller
    assert ctl.alarm is None, ctl.alarm
    assert ctl.active and ctl.client is not None  # Mxt still runs: no END, no timeout
    # what the generator sent, every packet that arrived (one this busy test process sent late may have been
    # overwritten in its controller cycle: that is the controller's count, not a limit)
    p = server.arrived[since - 5 :]
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / DT
    assert speed[:5].max() > 0.01  # it was moving then
    assert speed[-1] < 1e-3  # at rest now (the landing's last step is micrometres)
    assert np.linalg.norm(p[-1] - np.asarray(goal)) < ON_GOAL
    assert_within_limits(p)
    return p


def test_a_stopped_daemon_does_not_stop_the_stream(tmp_path: Path) -> None:
    # the controller as a thread of this test process: one that takes every packet, so that a stall of the
    # busy test process is not judged as the daemon's (the controller's own clock: test_robot_clock.py)
    with SimServer(cycle=DT, reply="immediate") as server:
        d, m = _start(tmp_path, server)
        try:
            ok, before = d.get("dmp/status")
            _playing_past(d, 0.3, tau=3.0)
            since = len(server.arrived)
            os.kill(d.proc.pid, signal.SIGSTOP)
            try:
                time.sleep(STOP_SECONDS)  # the stimulus itself: dmpd reads nothing for this long
                during = len(server.arrived) - since
            finally:
                os.kill(d.proc.pid, signal.SIGCONT)
            # a packet every cycle all along (the play ended meanwhile; the hold goes on), not a stream that
            # stopped once the pipe was full; half of them at least on a loaded machine
            assert during > 0.5 * STOP_SECONDS / DT, during
            _assert_unbroken_to_rest(server, since, m.g)
            d.session.close()  # the link may have timed out while dmpd was stopped: a new session
            d.connect()
            ok, after = d.get("dmp/status")
            assert ok and after["mode"] == "IDLE" and after["run_id"] is None
            gen = after["generator"]
            assert gen["pid"] == before["generator"]["pid"] and gen["restarts"] == 0 and gen["healthy"]
            pipe = gen["pipe"]
            assert pipe["dropped"] == 0  # the run's end is not lost (its finished message waited)
            if STOP_SECONDS >= PIPE_FILLS * 1.25:
                assert pipe["backlogs"] >= 1 and pipe["coalesced"] > 0  # the pipe did fill, and it coped
        finally:
            assert d.stop() == 0


def test_a_hangup_of_dmpd_s_process_group_does_not_reach_the_generator(tmp_path: Path) -> None:
    # the controller as a thread of this test process: one that takes every packet, so that a stall of the
    # busy test process is not judged as the daemon's (the controller's own clock: test_robot_clock.py)
    with SimServer(cycle=DT, reply="immediate") as server:
        d, m = _start(tmp_path, server, new_session=True)
        try:
            ok, before = d.get("dmp/status")
            gen_pid = before["generator"]["pid"]
            events: queue.Queue[dict[str, Any]] = queue.Queue()
            assert d.session is not None
            sub = d.session.declare_subscriber(
                "dmp/events", lambda s: events.put(json.loads(s.payload.to_bytes()))
            )
            run_id = _playing_past(d, 0.3, tau=3.0)
            since = len(server.arrived)
            os.killpg(d.proc.pid, signal.SIGHUP)  # what a closing terminal sends the job of `dmpd ... &`
            while True:  # the run's end, or the generator's death (the hangup killed it mid-motion)
                e = events.get(timeout=30)
                if (e.get("finished") and e.get("run_id") == run_id) or "generator died" in e["message"]:
                    break
            sub.undeclare()
            assert e.get("finished") and not e["stopped"] and "fault" not in e, e  # played to its end
            _assert_unbroken_to_rest(server, since, m.g)
            ok, after = d.get("dmp/status")
            assert ok and after["generator"]["pid"] == gen_pid and after["generator"]["restarts"] == 0
            # why: a session (and process group) of its own, and SIGHUP and SIGINT ignored in it
            assert os.getsid(gen_pid) != os.getsid(d.proc.pid)
            status = Path(f"/proc/{gen_pid}/status").read_text().splitlines()
            ignored = int(next(line for line in status if line.startswith("SigIgn:")).split()[1], 16)
            assert ignored & (1 << (signal.SIGHUP - 1)) and ignored & (1 << (signal.SIGINT - 1))

            # Ctrl-C at the terminal (SIGINT to the group): dmpd stops the arm smoothly, ENDs and exits 0
            _playing_past(d, 0.3, tau=3.0)
            since = len(server.arrived)
            os.killpg(d.proc.pid, signal.SIGINT)
            assert d.proc.wait(10) == 0
            deadline = time.monotonic() + 10.0
            while server.controller.client is not None:  # END: no event reaches this process for it
                assert time.monotonic() < deadline, "no END after the daemon's shutdown"
                time.sleep(0.02)
            ctl = server.controller
            assert ctl.alarm is None
            p = server.arrived[since - 5 :]
            speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / DT
            assert speed[:5].max() > 0.01 and speed[-1] < 1e-3  # moving, then brought to rest before END
            assert_within_limits(p)
        finally:
            d.stop()
