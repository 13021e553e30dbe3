"""The bench's jerk-limited minimum-time reference (bench/optimum.py) against two independent solvers: ruckig
on straight lines (where the path constraint leaves a one-dimensional jerk-limited problem, which ruckig
solves exactly) and TOPP-RA (bench_played's column: no jerk limit) as the jerk limit grows."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("casadi", reason="bench/optimum.py needs the bench extra: pip install -e '.[bench]'")

import ruckig

from bench.optimum import limits_used, minimum_time, reproduction_optimum
from dmpd.config import LimitsConfig
from dmpd.learn import Demonstration, learn, reproduce
from dmpd.testing.synthetic import minimum_jerk

V, A, J = 0.25, 2.0, 20.0  # the config's defaults, per axis


def _ruckig_duration(start, end, vel, acc, jerk) -> float:  # type: ignore[no-untyped-def]
    """ruckig's minimum time from rest at ``start`` to rest at ``end`` (phase-synchronised: on the line)."""
    n = len(start)
    inp = ruckig.InputParameter(n)
    inp.current_position, inp.target_position = list(start), list(end)
    inp.current_velocity = inp.current_acceleration = [0.0] * n
    inp.target_velocity = inp.target_acceleration = [0.0] * n
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = list(vel), list(acc), list(jerk)
    inp.synchronization = ruckig.Synchronization.Phase
    traj = ruckig.Trajectory(n)
    assert ruckig.Ruckig(n).calculate(inp, traj) == ruckig.Result.Working
    return traj.duration


def _line(start, end, samples: int = 40):  # type: ignore[no-untyped-def]
    sigma = np.linspace(0.0, 1.0, samples)
    return sigma, np.asarray(start) + np.outer(sigma, np.subtract(end, start))


@pytest.mark.parametrize(
    "start, end",
    [
        ([0.0], [0.3]),  # reaches V
        ([0.0], [0.02]),  # reaches A, not V
        ([0.0], [0.002]),  # reaches neither: jerk alone
        ([0.30, -0.10, 0.30], [0.45, 0.15, 0.25]),  # the y axis limits the line
        ([0.30, 0.00, 0.30], [0.31, 0.005, 0.30]),
    ],
)
def test_straight_line_rest_to_rest_takes_ruckigs_time(start, end) -> None:
    sigma, x = _line(start, end)
    n = len(start)
    opt = minimum_time(sigma, x, V, A, J, speed_bound=None, intervals=150)
    reference = _ruckig_duration(start, end, [V] * n, [A] * n, [J] * n)
    assert opt.status == "Solve_Succeeded"
    assert opt.duration == pytest.approx(reference, rel=0.01)
    # the play is on the line, from rest to rest, and keeps the limits between the nodes too
    assert opt.sigma[0] == pytest.approx(0.0, abs=1e-9) and opt.sigma[-1] == pytest.approx(1.0, abs=1e-9)
    assert abs(opt.sigma_d[-1]) < 1e-6 and abs(opt.sigma_dd[-1]) < 1e-6
    used = limits_used(opt, sigma, x, V, A, J)
    assert max(used) <= 1.001
    assert max(used) >= 0.999  # time-optimal: some limit is reached


def test_straight_line_with_per_axis_limits_is_the_one_dimensional_problem() -> None:
    """Other limits per axis: on the line s in [0, 1] each is a limit on s (V_i / |d_i| and so on) and the
    tightest one counts, which may be another axis for v, a and j; ruckig solves that 1-D problem."""
    start, end = np.array([0.30, -0.10, 0.30]), np.array([0.42, 0.12, 0.20])
    vel, acc, jerk = np.array([0.25, 0.15, 0.3]), np.array([1.0, 2.0, 2.5]), np.array([25.0, 20.0, 5.0])
    d = np.abs(end - start)
    sigma, x = _line(start, end)
    opt = minimum_time(sigma, x, vel, acc, jerk, speed_bound=None, intervals=150)
    reference = _ruckig_duration([0.0], [1.0], [(vel / d).min()], [(acc / d).min()], [(jerk / d).min()])
    assert opt.duration == pytest.approx(reference, rel=0.01)


def test_the_taught_speed_bounds_the_play() -> None:
    """A line taught in 3 s of its own time (sigma in seconds, 0.1 m/s along it): with sigmadot <= 1 it is the
    line with V lowered to the taught speed per axis; without the bound it is the arm's limits'."""
    start, end = np.array([0.30, -0.10, 0.30]), np.array([0.30, 0.20, 0.30])
    sigma = np.linspace(0.0, 3.0, 40)
    x = start + np.outer(sigma / 3.0, end - start)
    taught = np.abs(end - start) / 3.0
    bounded = minimum_time(sigma, x, V, A, J, speed_bound=1.0, intervals=150)
    free = minimum_time(sigma, x, V, A, J, speed_bound=None, intervals=150)
    assert bounded.sigma_d.max() <= 1.0 + 1e-9
    assert bounded.duration == pytest.approx(
        _ruckig_duration([0.0], [0.3], [min(V, taught[1])], [A], [J]), rel=0.01
    )
    assert free.duration == pytest.approx(_ruckig_duration([0.0], [0.3], [V], [A], [J]), rel=0.01)


@pytest.mark.slow
def test_approaches_topp_ra_from_above_as_the_jerk_limit_grows() -> None:
    """A learned arc taught at 2x the velocity limit (bench_played's case, without the renderer): the
    jerk-limited optimum is above the TOPP-RA time (bench_played's column, same segment and limits, no jerk
    limit), falls towards it as J grows, and at 100x J is within 1 % of it."""
    pytest.importorskip("toppra", reason="the TOPP-RA reference needs the bench extra")
    from bench.bench_played import _arc, _timed, _topp

    limits = LimitsConfig()
    path, move = _timed(_arc, 2.0 * V, "v")
    t = np.arange(0.0, move + 0.8, 1 / 60)
    motion = learn(Demonstration(t, path(t)), "arc")
    roll = reproduce(motion, dt=0.0005, duration=4 * motion.tau)
    topp = _topp(roll, limits, True)
    times = []
    for factor in (1, 10, 100):
        opt = reproduction_optimum(roll, limits, jerk=np.full(3, factor * J))
        assert opt.status == "Solve_Succeeded"
        assert opt.sigma_d.max() <= 1.0 + 1e-9
        times.append(opt.duration)
        if factor == 1:
            speed = np.linalg.norm(roll.xd, axis=1)
            k5 = int(speed.argmax()) + int(np.nonzero(speed[speed.argmax() :] < 0.05 * speed.max())[0][0])
            used = limits_used(opt, roll.t[: k5 + 1], roll.x[: k5 + 1], V, A, J, xd=roll.xd[: k5 + 1])
            assert used[0] <= 1.002 and used[1] <= 1.002 and used[2] <= 1.05
    assert times[0] > times[1] > times[2]
    assert times[0] >= 1.02 * topp  # the jerk limit costs time on this arc
    # within the two grids' errors (each a few 0.1 %) of TOPP-RA at 100x J, and never clearly below it
    assert 0.995 * topp <= times[2] <= 1.01 * topp


def test_minimum_jerk_start_is_feasible_and_optimum_is_faster() -> None:
    """The solver's start (the minimum-jerk time law at the shortest feasible duration) is slower than the
    optimum: the optimum is not the start returned."""
    u = np.linspace(0.0, 1.0, 200)
    x = np.outer(minimum_jerk(u), [0.1, 0.2, 0.0]) + np.array([0.3, 0.0, 0.3])
    x[:, 2] += 0.05 * np.sin(np.pi * u)
    opt = minimum_time(u * 1.5, x, V, A, J, intervals=100)
    # the minimum-jerk law's peak rate is 1.875: at the bound sigmadot <= 1 it takes 1.875 x 1.5 s at least
    assert opt.duration < 1.875 * 1.5
    assert opt.iterations > 0


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"sigma": np.array([0.0, 1.0, 0.5, 2.0])}, "sigma"),
        ({"x": np.full((10, 3), np.nan)}, "x"),
        ({"x": np.zeros((9, 3))}, "x"),
        ({"velocity": [0.25, 0.0, 0.25]}, "velocity"),
        ({"jerk": -1.0}, "jerk"),
        ({"speed_bound": 0.0}, "speed_bound"),
        ({"intervals": 3}, "intervals"),
    ],
)
def test_bad_input_names_the_field(kwargs, field) -> None:
    args = {
        "sigma": np.linspace(0.0, 1.0, 10),
        "x": np.zeros((10, 3)),
        "velocity": V,
        "acceleration": A,
        "jerk": J,
    }
    args.update(kwargs)
    if "sigma" in kwargs:
        args["x"] = np.zeros((len(args["sigma"]), 3))
    with pytest.raises(ValueError, match=f"^{field}:"):
        minimum_time(**args)
