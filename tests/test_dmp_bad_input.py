"""Bad inputs to the integrator raise a ValueError naming the field and change nothing."""

import numpy as np
import pytest
from motion_helpers import make_motion

from dmpd.dmp import Integrator, alpha_for_final_phase
from dmpd.motion import Motion

ALPHA = alpha_for_final_phase(0.01)


def _integrator() -> Integrator:
    integ = Integrator(integ_motion())
    for _ in range(20):
        integ.step()
    return integ


def _snapshot(integ: Integrator) -> tuple:
    return (integ.x.copy(), integ.xd.copy(), integ.goal, integ.goal_target, integ.tau, integ.s, integ.t)


def _same(a: tuple, b: tuple) -> bool:
    return all(np.array_equal(u, v) for u, v in zip(a, b, strict=True))


@pytest.mark.parametrize(
    "goal", [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [0.1, 0.2], [[0.1, 0.2, 0.3]], "abc"]
)
def test_bad_goal(goal):
    integ = _integrator()
    before = _snapshot(integ)
    with pytest.raises(ValueError, match="goal"):
        integ.set_goal(goal)
    assert _same(before, _snapshot(integ))


@pytest.mark.parametrize("tau", [0.0, -1.0, np.nan, np.inf, "x"])
def test_bad_tau(tau):
    integ = _integrator()
    before = _snapshot(integ)
    with pytest.raises(ValueError, match="tau"):
        integ.set_tau(tau)
    assert _same(before, _snapshot(integ))
    with pytest.raises(ValueError, match="tau"):
        integ.start(tau=tau)


@pytest.mark.parametrize(
    "pts", [[0.1, 0.2, 0.3], [[0.1, 0.2]], [[np.nan, 0.0, 0.0]], "abc", [[0.1, 0.2, 0.3], [0.1, 0.2]]]
)
def test_bad_obstacles(pts):
    integ = _integrator()
    with pytest.raises(ValueError, match="obstacles"):
        integ.set_obstacles(pts)


@pytest.mark.parametrize("err", [np.nan, np.inf, "x"])
def test_bad_tracking_error(err):
    integ = _integrator()
    before = _snapshot(integ)
    with pytest.raises(ValueError, match="tracking_error"):
        integ.step(tracking_error=err)
    assert _same(before, _snapshot(integ))


def test_bad_dt_and_start():
    integ = _integrator()
    with pytest.raises(ValueError, match="dt"):
        integ.step(dt=0.0)
    with pytest.raises(ValueError, match="dt"):
        Integrator(integ_motion(), dt=-1.0)
    with pytest.raises(ValueError, match="x0"):
        integ.start(x0=[0.0, 0.0])
    with pytest.raises(ValueError, match="v0"):
        integ.start(v0=[np.nan, 0.0, 0.0])


@pytest.mark.parametrize(
    ("option", "value"),
    [("gamma", np.nan), ("beta", np.inf), ("a_e", -1.0), ("a_e", "x"), ("goal_rate", 0.0)],
)
def test_bad_integrator_options(option, value):
    with pytest.raises(ValueError, match=option):
        Integrator(integ_motion(), **{option: value})


def integ_motion() -> Motion:
    return make_motion(np.zeros((3, 5)), [0.0, 0.0, 0.0], [0.3, 0.0, 0.0], 2.0)
