"""The ruckig limiter alone: tracking, limits by finite differences, the workspace box, stop and approach."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpd.config import Config, LimitsConfig, WorkspaceConfig
from dmpd.generator import Limiter, LimiterMode

CFG = Config()
DT = CFG.robot.cycle
V, A, J = 0.25, 2.0, 20.0
LO, HI = np.array(CFG.workspace.min), np.array(CFG.workspace.max)
# The limiter's output is float64: finite differences of positions near 0.6 m carry rounding noise of at
# most 8 * 1.1e-16 * 0.6 / dt^3 = 1.5e-9 m/s^3 in jerk (less in acceleration and velocity), and ruckig's own
# arithmetic is good to ~1e-11 relative. A relative tolerance of 1e-6 is far above both, far below a breach.
REL = 1e-6
EPS = 1e-9  # metres, for the box


def fd_max(p: np.ndarray) -> tuple[float, float, float]:
    """Largest |velocity|, |acceleration|, |jerk| per axis by finite differences of positions."""
    return (
        float(np.abs(np.diff(p, 1, axis=0)).max() / DT),
        float(np.abs(np.diff(p, 2, axis=0)).max() / DT**2),
        float(np.abs(np.diff(p, 3, axis=0)).max() / DT**3),
    )


def limiter(start=(0.35, 0.0, 0.3)) -> Limiter:
    lim = Limiter(CFG.limits, CFG.workspace, DT)
    lim.reset(start)
    return lim


def test_follows_a_feasible_target_to_a_micrometre() -> None:
    lim = limiter()
    errors = []
    for k in range(800):
        t = k * DT
        x = [0.35 + 0.05 * math.sin(t), 0.05 * math.sin(2 * t), 0.3 + 0.02 * (1 - math.cos(t))]
        v = [0.05 * math.cos(t), 0.1 * math.cos(2 * t), 0.02 * math.sin(t)]
        a = [-0.05 * math.sin(t), -0.2 * math.sin(2 * t), 0.02 * math.cos(t)]
        p = lim.follow(x, v, a)
        errors.append(math.dist(p, x))
    # the target starts moving while the filter rests: a short transient, then it holds on
    assert max(errors[300:]) < 2e-6  # 1 um: the horizon prediction (see the limiter docstring)
    assert not lim.limited


def test_a_target_within_the_limits_is_sent_as_it_is_and_rejoined_after_a_jump() -> None:
    # A smooth target within the limits is passed through unchanged (no ruckig plan: a 2-cycle plan would
    # leave ~1 um of its own); a step the limits forbid goes to ruckig and is flagged, and once the target
    # is smooth again and reached the command is the target itself again.
    lim = limiter()

    def target(t: float, offset: float) -> tuple[list[float], list[float], list[float]]:
        x = [0.35 + 0.05 * math.sin(t), offset + 0.05 * math.sin(2 * t), 0.3 + 0.02 * (1 - math.cos(t))]
        v = [0.05 * math.cos(t), 0.1 * math.cos(2 * t), 0.02 * math.sin(t)]
        a = [-0.05 * math.sin(t), -0.2 * math.sin(2 * t), 0.02 * math.cos(t)]
        return x, v, a

    # at rest on the target's start: its velocity and acceleration begin at the limiter's (0)
    lim.reset(target(0.0, 0.0)[0])
    for k in range(400):
        x, v, a = target(0.0, 0.0) if k < 50 else target((k - 50) * DT, 0.0)
        if k == 50:
            lim.reset(lim.position)  # at rest there; the sine starts with v, a != 0: a jump
        lim.follow(x, v, a)
    sent = []
    for k in range(400, 700):
        x, v, a = target((k - 50) * DT, 0.0)
        sent.append((list(lim.follow(x, v, a)), x, lim.limited))
    # long after the start's jump: every command is the target, bit for bit
    assert all(p == x and not limited for p, x, limited in sent[-200:])
    # a 2 mm step of the target (a jump in position) is the limiter's business, then rejoined
    out, flags = [], []
    for k in range(700, 1600):
        x, v, a = target((k - 50) * DT, 0.002)
        out.append(list(lim.follow(x, v, a)))
        flags.append(lim.limited)
    assert flags[0] and any(flags)
    assert not any(flags[-100:])
    assert out[-1] == target((1599 - 50) * DT, 0.002)[0]
    for got, limit in zip(fd_max(np.array(out)), (V, A, J), strict=True):
        assert got <= limit * (1 + REL)


def test_an_infeasible_target_never_breaks_a_limit_and_is_flagged() -> None:
    lim = limiter()
    out = []
    flagged = 0
    for k in range(900):
        t = k * DT
        w = 4.0  # 1.2 m/s and 4.8 m/s^2 peak on x: far beyond the limits
        x = [0.35 + 0.3 * math.sin(w * t), 0.4 * math.sin(2 * t), 0.3 + 0.35 * math.cos(1.3 * t)]
        v = [0.3 * w * math.cos(w * t), 0.8 * math.cos(2 * t), -0.455 * math.sin(1.3 * t)]
        a = [-0.3 * w * w * math.sin(w * t), -1.6 * math.sin(2 * t), -0.5915 * math.cos(1.3 * t)]
        out.append(list(lim.follow(x, v, a)))
        flagged += lim.limited
    p = np.array(out)
    vmax, amax, jmax = fd_max(p)
    assert vmax <= V * (1 + REL) and amax <= A * (1 + REL) and jmax <= J * (1 + REL)
    assert vmax > 0.99 * V and amax > 0.9 * A  # it really was pushed to the limits
    assert np.all(p >= LO - EPS) and np.all(p <= HI + EPS)  # the target left the box; the command did not
    assert flagged > 100
    assert lim.error is None


@settings(max_examples=40, deadline=None)
@given(
    targets=st.lists(
        st.tuples(
            st.integers(1, 60),
            st.lists(st.floats(-0.2, 0.8), min_size=3, max_size=3),
            st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
            st.lists(st.floats(-50.0, 50.0), min_size=3, max_size=3),
        ),
        min_size=1,
        max_size=8,
    )
)
def test_random_jumping_targets_keep_limits_and_box(targets) -> None:
    """Targets jump anywhere (also outside the box) with any velocity and acceleration."""
    lim = limiter()
    out = [list(lim.position)]
    for hold, x, v, a in targets:
        for _ in range(hold):
            out.append(list(lim.follow(x, v, a)))
    lim.stop()
    for _ in range(200):
        out.append(list(lim.step()))
    p = np.array(out)
    vmax, amax, jmax = fd_max(p) if len(p) > 3 else (0.0, 0.0, 0.0)
    assert vmax <= V * (1 + REL) and amax <= A * (1 + REL) and jmax <= J * (1 + REL)
    assert np.all(p >= LO - EPS) and np.all(p <= HI + EPS)
    assert lim.mode == LimiterMode.HOLD and lim.error is None


def test_stop_decelerates_within_limits_and_holds() -> None:
    lim = limiter((0.2, -0.3, 0.1))
    for _ in range(300):  # full speed along the box diagonal
        lim.follow([0.5, 0.3, 0.55], [0.25, 0.25, 0.25], [0.0, 0.0, 0.0])
    assert math.dist(lim.velocity, (0, 0, 0)) > 0.2
    out = [list(lim.position)]
    lim.stop()
    steps = 0
    while not lim.at_rest:
        out.append(list(lim.step()))
        steps += 1
        assert steps < 200
    held = list(lim.position)
    for _ in range(20):
        out.append(list(lim.step()))
    p = np.array(out)
    vmax, amax, jmax = fd_max(p)
    assert vmax <= V * (1 + REL) and amax <= A * (1 + REL) and jmax <= J * (1 + REL)
    assert np.all(p[-20:] == held)
    assert lim.velocity == [0.0, 0.0, 0.0] and lim.acceleration == [0.0, 0.0, 0.0]


def test_approach_from_outside_the_box_never_goes_farther_out() -> None:
    home = (0.365, 0.0, 0.645)  # the simulated RV-3SB's home: z above the box
    lim = limiter(home)
    out = [list(lim.position)]
    lim.approach([0.3, 0.1, 0.4])
    while lim.mode == LimiterMode.APPROACH:
        out.append(list(lim.step()))
        assert len(out) < 1000
    p = np.array(out)
    assert p[:, 2].max() <= home[2] + EPS
    assert np.all(np.diff(p[:, 2]) <= EPS)  # straight in, monotone
    np.testing.assert_allclose(p[-1], [0.3, 0.1, 0.4], atol=1e-9)
    vmax, amax, jmax = fd_max(p)
    assert vmax <= V * (1 + REL) and amax <= A * (1 + REL) and jmax <= J * (1 + REL)


def test_following_from_outside_the_box_comes_in_and_stays() -> None:
    lim = limiter((0.365, 0.0, 0.645))
    out = []
    for _ in range(600):
        out.append(list(lim.follow([0.4, 0.0, 0.7], [0.0, 0.0, 0.1], [0.0, 0.0, 0.0])))
    p = np.array(out)
    assert p[:, 2].max() <= 0.645 + EPS
    assert abs(p[-1, 2] - HI[2]) < 1e-9  # at the wall, where the clipped target is
    inside = np.flatnonzero(p[:, 2] <= HI[2] + EPS)
    assert inside.size and np.all(p[inside[0] :, 2] <= HI[2] + EPS)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: Limiter(CFG.limits, CFG.workspace, 0.0), "dt"),
        (lambda: limiter().reset([0.1, math.nan, 0.2]), "position"),
        (lambda: limiter().approach([0.9, 0.0, 0.3]), "outside the workspace"),
        (lambda: limiter().approach([0.3, 0.0]), "start"),
    ],
)
def test_bad_arguments_name_the_problem(call, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        call()


def test_other_limits_are_respected_too() -> None:
    limits = LimitsConfig(velocity=(0.1, 0.05, 0.2), acceleration=(0.5, 1.0, 3.0), jerk=(5.0, 30.0, 10.0))
    ws = WorkspaceConfig(min=(0.0, -0.5, 0.0), max=(1.0, 0.5, 1.0))
    lim = Limiter(limits, ws, 0.0035)
    lim.reset((0.5, 0.0, 0.5))
    out = []
    for k in range(1500):
        s = 1.0 if (k // 300) % 2 else -1.0
        out.append(list(lim.follow([0.5 + 0.3 * s, -0.3 * s, 0.5 + 0.2 * s], [0, 0, 0], [0, 0, 0])))
    p = np.array(out)
    speeds = []
    for i in range(3):
        d = p[:, i]
        speeds.append(np.abs(np.diff(d)).max() / 0.0035 / limits.velocity[i])
        assert speeds[-1] <= 1 + REL
        assert np.abs(np.diff(d, 2)).max() / 0.0035**2 <= limits.acceleration[i] * (1 + REL)
        assert np.abs(np.diff(d, 3)).max() / 0.0035**3 <= limits.jerk[i] * (1 + REL)
    # time synchronisation: the slowest axis (y, 0.05 m/s) runs at its limit, the others wait for it
    assert speeds[1] > 0.99 and max(speeds[0], speeds[2]) < 0.99
