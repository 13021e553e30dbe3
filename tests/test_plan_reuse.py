"""A plan is reused for the play that asks for it by its plan_id while nothing it depends on changed: the
arm's joints and hold compared to a resolution, not bit for bit (the controller's joints of one and the
same hold move in their last float32 bits)."""

from __future__ import annotations

import math

from dmpd.bus.payloads import parse_play
from dmpd.config import WorkspaceConfig
from dmpd.learn import learn
from dmpd.queries import Plans, _plan_signature
from dmpd.testing.synthetic import synthetic_demonstration

HOME = [0.0, 0.0, math.pi / 2, 0.0, math.pi / 2, 0.0]


_MOTION = learn(synthetic_demonstration()[0], "parabola")


def _status(joints: list[float], x: list[float]) -> dict:
    return {"mode": "IDLE", "x": x, "arm": {"joints": joints}}


def _signature(joints: list[float], x: list[float] = (0.365, 0.0, 0.645)) -> tuple:
    motion = _MOTION
    req = parse_play("dmp/play", {"motion": motion.name, "tau": 2.0}, WorkspaceConfig())
    return _plan_signature(req, motion, None, _status(joints, list(x)))


def test_a_plan_is_reused_when_the_joints_moved_in_their_last_float32_bits() -> None:
    # the joints of the home pose once its hold went over the wire in float32 (seen after the first MOVE)
    after_move = [
        2.0358729813096943e-08,
        -4.4e-16,
        1.5707963705062866,
        -8.742277657347586e-08,
        1.5707963705062866,
        2.0358729813096943e-08,
    ]
    planned = _signature(HOME)
    plans = Plans()
    plan_id = plans.keep(planned, {"feasible": True, "duration_s": 2.0})
    assert plans.take(plan_id, _signature(after_move)) is not None
    assert _signature([-0.0, -0.0, math.pi / 2, -0.0, math.pi / 2, -0.0]) == planned  # -0.0 is 0.0


def test_a_plan_is_not_reused_once_the_arm_or_its_hold_moved() -> None:
    planned = _signature(HOME)
    moved = list(HOME)
    moved[0] += 1e-4  # 0.1 mrad: 40 um at the flange
    assert _signature(moved) != planned
    assert _signature(HOME, (0.365, 0.0, 0.6451)) != planned
