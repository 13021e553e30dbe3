"""A play right after the generator started waits for the controller's first reply: the supervisor's
``arm_joints`` waits for the first status that has the arm's joints (CI saw "the arm's joints are not known
yet ... try again" from a play sent at "generator running")."""

from __future__ import annotations

import asyncio

from daemon_helpers import write_config

from dmpd.config import load_config
from dmpd.generator import messages as msg
from dmpd.supervisor import GeneratorSupervisor


def supervisor(tmp_path) -> GeneratorSupervisor:
    cfg = load_config(write_config(tmp_path, 0))  # its run records under tmp_path
    return GeneratorSupervisor(
        cfg, asyncio.Event(), lambda *a, **k: None, lambda: None, lambda s: None, "dmp/play", "dmp/ack"
    )


async def test_a_play_waits_for_the_first_status_with_the_arm_s_joints(tmp_path) -> None:
    sup = supervisor(tmp_path)
    waiting = asyncio.create_task(sup.arm_joints(5.0))
    await asyncio.sleep(0)  # the waiter is registered
    sup.on_message(msg.Status({"mode": "IDLE", "arm": {"joints": None}}))  # the generator's first status
    await asyncio.sleep(0)
    assert not waiting.done()
    joints = [0.0, 10.0, 90.0, 0.0, 80.0, 0.0]
    sup.on_message(msg.Status({"mode": "IDLE", "arm": {"joints": joints}}))  # after the first reply
    assert await asyncio.wait_for(waiting, 1.0) == joints


async def test_no_reply_within_the_wait_is_none_and_a_known_arm_answers_at_once(tmp_path) -> None:
    sup = supervisor(tmp_path)
    assert await sup.arm_joints(0.05) is None
    sup.on_message(msg.Status({"mode": "IDLE", "arm": {"joints": [1.0] * 6}}))
    assert await sup.arm_joints(0.0) == [1.0] * 6
