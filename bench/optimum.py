"""The jerk-limited minimum-time play of a given path: the bench's reference for "how fast could it be".

Notation: sigma is the path's own parameter (for a DMP, its nominal time: the reproduction x(sigma) plays the
taught motion at sigma = t), x' = dx/dsigma, x'' and x''' the next derivatives, S the end of the path. A play
is a time law sigma(t) from sigma = 0 at rest to sigma = S at rest, with sigmadot = dsigma/dt >= 0 (the path
is kept point for point, in order); sigmaddot and sigmadddot are the next time derivatives. By the chain rule
the Cartesian velocity, acceleration and jerk are

    v = x' sigmadot
    a = x'' sigmadot^2 + x' sigmaddot
    j = x''' sigmadot^3 + 3 x'' sigmadot sigmaddot + x' sigmadddot

and the problem is: minimise the duration T over the time laws with, on every axis i, |v_i| <= V_i,
|a_i| <= A_i, |j_i| <= J_i, and sigmadot <= 1 when the play may be nowhere faster than taught
(``speed_bound``). Without the jerk limit this is time-optimal path parametrisation (Bobrow, Dubowsky and
Gibson, IJRR 4(3), 1985; Pham and Pham, "A new approach to time-optimal path parameterization based on
reachability analysis", IEEE T-RO 34(3), 2018, which ``toppra`` implements), convex in b = sigmadot^2 on a
grid of sigma. The jerk term makes it non-convex (it holds sigmadot^3 and sigmadot sigmaddot), so it is solved
here as a non-linear program by direct collocation in time (Betts, "Practical Methods for Optimal Control and
Estimation Using Nonlinear Programming", SIAM 2010), with IPOPT (Waechter and Biegler, Math. Prog. 106(1),
2006) through CasADi (Andersson et al., Math. Prog. Comp. 11(1), 2019):

- The unknowns are the duration T and, on N intervals of lengths h_k = f_k T (fixed fractions f_k: 1/20 of
  the others at both ends, growing to them over ~30 intervals, ``interval_fractions``), the state (sigma,
  sigmadot, sigmaddot) at the N + 1 nodes and a constant sigmadddot on each interval. The state moves by the
  exact solution of the triple integrator (sigma_{k+1} = sigma_k + h_k sigmadot_k + h_k^2/2 sigmaddot_k +
  h_k^3/6 sigmadddot_k, and so on), so sigma(t) is a C2 piecewise cubic, the form of every jerk-limited
  profile (ruckig's too). The objective is T itself.
- The limits are imposed where the solver can see them: v and a at the nodes; j at both ends of each
  interval (with that interval's sigmadddot), and a and j at its midpoint (the cubic's own state there). x',
  x'' and x''' are read at that sigma from cubic B-splines through the sampled path (x''' by finite
  differences of the samples of x''). Between these points a limit can still be exceeded a little: on a
  straight line only v, by at most J h^2 / 8; on the bench's DMP paths at 300 intervals, sampled every 0.2 ms
  (``limits_used``), v and a by < 0.1 % and j by 0.5-1.2 % (with the nodes alone j went 10-40 % over J: the
  solver put short bursts of sigmaddot between them; on equal intervals up to 17 % in the first few ms).
- The grid's own cost: the optimum on N intervals is a little longer than the continuous one (the switches
  of sigmadddot fall on nodes), by about c / N: 300 -> 600 intervals shortened the bench's cases by
  0.02-0.15 % (200 -> 600 by 0.04-0.3 %), so at the default 300 it is ~0.05-0.3 % above the continuous
  optimum. At 100x J (no jerk limit in effect) it is within 0.4 % of TOPP-RA, on either side (TOPP-RA has
  a grid of its own, 400 points of sigma).
- The start is a feasible play: the minimum-jerk time law sigma = S (10 u^3 - 15 u^4 + 6 u^5), u = t / T0,
  with T0 the smallest duration at which it keeps every limit (v, a and j scale as 1 / T0, 1 / T0^2 and
  1 / T0^3).

Independent of dmpd's own time scaling (``dmpd.dmp.temporal``): nothing of it is used. Validated in
tests/test_bench_optimum.py against ruckig (rest to rest on straight lines, one and three axes, with and
without the taught-speed bound: within 1 %) and against TOPP-RA as J grows (falling towards it, and within
1 % of it at 100x J). A solve takes 1-9 s on the bench's paths (40-80 IPOPT iterations, most of the time in
the sparse linear solves).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

Vec = NDArray[np.float64]


@dataclass(frozen=True)
class Optimum:
    """A minimum-time play: its duration (s), the time of each node (N + 1,), the state at the nodes, the
    constant sigmadddot of each interval (N,), and IPOPT's return status."""

    duration: float
    t: Vec
    sigma: Vec
    sigma_d: Vec
    sigma_dd: Vec
    sigma_ddd: Vec
    status: str
    iterations: int


def sample(opt: Optimum, dt: float) -> tuple[Vec, Vec, Vec, Vec]:
    """sigma(t) and its first three derivatives every ``dt`` from 0 to the end (the exact piecewise cubic
    between the nodes)."""
    t = np.arange(0.0, opt.duration, dt)
    k = np.clip(np.searchsorted(opt.t, t, side="right") - 1, 0, len(opt.sigma_ddd) - 1)
    e = t - opt.t[k]
    u = opt.sigma_ddd[k]
    s0, v0, a0 = opt.sigma[k], opt.sigma_d[k], opt.sigma_dd[k]
    return (
        s0 + v0 * e + a0 * e**2 / 2 + u * e**3 / 6,
        v0 + a0 * e + u * e**2 / 2,
        a0 + u * e,
        u,
    )


def limits_used(
    opt: Optimum,
    sigma: ArrayLike,
    x: ArrayLike,
    velocity: ArrayLike,
    acceleration: ArrayLike,
    jerk: ArrayLike,
    *,
    xd: ArrayLike | None = None,
    xdd: ArrayLike | None = None,
    dt: float = 2e-4,
) -> tuple[float, float, float]:
    """The largest per-axis |v| / V, |a| / A and |j| / J of the play sampled every ``dt`` (between the nodes
    too), the path's derivatives interpolated linearly on its grid: how far the node-wise limits hold."""
    sg = np.asarray(sigma, dtype=float)
    xs = np.asarray(x, dtype=float)
    d = _derivatives(
        sg, xs, None if xd is None else np.asarray(xd, float), None if xdd is None else np.asarray(xdd, float)
    )
    s, s1, s2, s3 = sample(opt, dt)
    x1, x2, x3 = (np.stack([np.interp(s, sg, di[:, i]) for i in range(di.shape[1])], axis=1) for di in d)
    v = x1 * s1[:, None]
    a = x2 * s1[:, None] ** 2 + x1 * s2[:, None]
    j = x3 * s1[:, None] ** 3 + 3 * x2 * (s1 * s2)[:, None] + x1 * s3[:, None]
    return tuple(
        float((np.abs(q) / np.asarray(lim, dtype=float)).max())
        for q, lim in ((v, velocity), (a, acceleration), (j, jerk))
    )


def interval_fractions(n: int) -> Vec:
    """The intervals' lengths as fractions of the duration: 1/20 of the others' at the start and the end,
    growing to them over ~30 intervals. A taught motion may start with a jerk above J (the DMP's
    acceleration ramps up from 0): the play's sigmadot then rises to its bound within a few ms, and on equal
    intervals of T / 300 the jerk between the first nodes went up to 17 % over J (1.1 % graded)."""
    k = np.arange(n)
    w = 1.0 - 0.95 * np.exp(-k / 12.0) - 0.95 * np.exp(-(n - 1 - k) / 12.0)
    return w / w.sum()


def _check_path(sigma: Vec, x: Vec) -> None:
    if sigma.ndim != 1 or len(sigma) < 4:
        raise ValueError(f"sigma: must be a 1-D grid of at least 4 points, got shape {sigma.shape}")
    if not np.all(np.diff(sigma) > 0.0):
        raise ValueError("sigma: must be strictly increasing")
    if x.ndim != 2 or x.shape[0] != len(sigma):
        raise ValueError(f"x: must be (len(sigma), d) = ({len(sigma)}, d), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("x: must be finite")


def _derivatives(sigma: Vec, x: Vec, xd: Vec | None, xdd: Vec | None) -> tuple[Vec, Vec, Vec]:
    """x', x'', x''' on the grid: the given ones, the rest by finite differences of the next lower one."""
    d1 = np.gradient(x, sigma, axis=0) if xd is None else np.asarray(xd, dtype=float)
    d2 = np.gradient(d1, sigma, axis=0) if xdd is None else np.asarray(xdd, dtype=float)
    d3 = np.gradient(d2, sigma, axis=0)
    return d1, d2, d3


def _start_duration(sigma: Vec, d: tuple[Vec, Vec, Vec], lim: tuple[Vec, Vec, Vec], vmax: float) -> float:
    """The shortest T0 at which the minimum-jerk time law keeps every limit (and sigmadot <= vmax)."""
    u = np.linspace(0.0, 1.0, 2001)
    span = sigma[-1] - sigma[0]
    s = sigma[0] + span * u**3 * (10 - 15 * u + 6 * u**2)
    s1 = span * 30 * u**2 * (1 - u) ** 2  # dsigma/du, d2, d3 at T0 = 1
    s2 = span * 60 * u * (1 - u) * (1 - 2 * u)
    s3 = span * 60 * (1 - 6 * u + 6 * u**2)
    x1, x2, x3 = (np.stack([np.interp(s, sigma, di[:, i]) for i in range(di.shape[1])], axis=1) for di in d)
    v = np.abs(x1 * s1[:, None])
    a = np.abs(x2 * s1[:, None] ** 2 + x1 * s2[:, None])
    j = np.abs(x3 * s1[:, None] ** 3 + 3 * x2 * (s1 * s2)[:, None] + x1 * s3[:, None])
    t0 = max(
        (v / lim[0]).max(),
        np.sqrt((a / lim[1]).max()),
        np.cbrt((j / lim[2]).max()),
        s1.max() / vmax if np.isfinite(vmax) else 0.0,
    )
    return max(float(t0) * 1.02, 1e-2)  # a path that does not move, unbounded: any short start will do


def minimum_time(
    sigma: ArrayLike,
    x: ArrayLike,
    velocity: ArrayLike,
    acceleration: ArrayLike,
    jerk: ArrayLike,
    *,
    xd: ArrayLike | None = None,
    xdd: ArrayLike | None = None,
    speed_bound: float | None = 1.0,
    intervals: int = 300,
) -> Optimum:
    """The minimum-time play of the path x(sigma) (samples (n, d) on the grid ``sigma``) from rest at
    sigma[0] to rest at sigma[-1], keeping the per-axis limits (scalars or (d,)) at every node, and
    sigmadot <= ``speed_bound`` (None: no bound). ``xd``, ``xdd``: x' and x'' on the grid when known (a DMP's
    reproduction gives them), else finite differences. Raises RuntimeError when IPOPT finds no solution."""
    import casadi as ca

    sg = np.asarray(sigma, dtype=float)
    xs = np.asarray(x, dtype=float)
    _check_path(sg, xs)
    dims = xs.shape[1]
    lim = tuple(
        np.broadcast_to(np.asarray(v, dtype=float), (dims,)).copy() for v in (velocity, acceleration, jerk)
    )
    for name, value in zip(("velocity", "acceleration", "jerk"), lim, strict=True):
        if not np.all(np.isfinite(value) & (value > 0.0)):
            raise ValueError(f"{name}: must be finite and > 0 per axis, got {value.tolist()}")
    vmax = np.inf if speed_bound is None else float(speed_bound)
    if not vmax > 0.0:
        raise ValueError(f"speed_bound: must be > 0 or None, got {speed_bound!r}")
    if intervals < 10:
        raise ValueError(f"intervals: must be >= 10, got {intervals}")
    d = _derivatives(
        sg, xs, None if xd is None else np.asarray(xd, float), None if xdd is None else np.asarray(xdd, float)
    )

    # sigma is shifted to start at 0 and scaled to [0, 1] for the solver (u = (sigma - sigma0) / span); the
    # splines take the scaled argument.
    s0, span = sg[0], sg[-1] - sg[0]
    grid = ((sg - s0) / span).tolist()
    table = np.hstack(d)  # (n, 3 d): x', x'', x''' side by side
    path = ca.interpolant("path", "bspline", [grid], table.ravel(order="C").tolist())

    n = intervals
    opti = ca.Opti()
    duration = opti.variable()
    q = opti.variable(n + 1)  # scaled sigma in [0, 1]
    qd = opti.variable(n + 1)  # sigmadot (1/s of the scaled parameter: sigmadot = span qd)
    qdd = opti.variable(n + 1)
    qddd = opti.variable(n)
    fractions = interval_fractions(n)
    h = duration * ca.DM(fractions)
    opti.subject_to(q[1:] == q[:-1] + h * qd[:-1] + h**2 / 2 * qdd[:-1] + h**3 / 6 * qddd)
    opti.subject_to(qd[1:] == qd[:-1] + h * qdd[:-1] + h**2 / 2 * qddd)
    opti.subject_to(qdd[1:] == qdd[:-1] + h * qddd)
    opti.subject_to([q[0] == 0, qd[0] == 0, qdd[0] == 0, q[n] == 1, qd[n] == 0, qdd[n] == 0])
    opti.subject_to(opti.bounded(0, q, 1))
    opti.subject_to(qd >= 0)
    if np.isfinite(vmax):
        opti.subject_to(qd * span <= vmax)
    opti.subject_to(duration >= 1e-3)

    lookup = path.map(n + 1)
    bounds = [ca.DM(li.reshape(-1, 1)) for li in lim]

    def keep_limits(qr, qdr, qddr, ur, which: str) -> None:  # type: ignore[no-untyped-def]
        """The limits named in ``which`` ("v", "a", "j") at the states (rows of n + 1 or n values; a row of
        n is padded to n + 1 for the map and the last value dropped), with the jerk control ur."""
        m = qr.shape[1]
        pad = (lambda r: ca.horzcat(r, r[:, -1])) if m == n else (lambda r: r)
        values = lookup(pad(qr))[:, :m]
        # derivatives with respect to the scaled parameter: d/dq = span d/dsigma
        x1 = values[0:dims, :] * span
        x2 = values[dims : 2 * dims, :] * span**2
        x3 = values[2 * dims : 3 * dims, :] * span**3

        def rep(r):  # type: ignore[no-untyped-def]
            return ca.repmat(r, dims, 1)

        exprs = {
            "v": lambda: x1 * rep(qdr),
            "a": lambda: x2 * rep(qdr**2) + x1 * rep(qddr),
            "j": lambda: x3 * rep(qdr**3) + 3 * x2 * rep(qdr * qddr) + x1 * rep(ur),
        }
        for key in which:
            b = ca.repmat(bounds["vaj".index(key)], 1, m)
            opti.subject_to(opti.bounded(-b, exprs[key](), b))

    # v and a at the nodes; j at the start and the end of each interval (with its jerk control) and at its
    # midpoint (the cubic's own state there), a at the midpoint too: without the midpoints the solver put
    # short bursts of sigmaddot between the nodes and the jerk sampled finely went 10-40 % over J
    u_r = qddd.T
    keep_limits(q.T, qd.T, qdd.T, None, "va")
    keep_limits(q[:-1].T, qd[:-1].T, qdd[:-1].T, u_r, "j")
    keep_limits(q[1:].T, qd[1:].T, qdd[1:].T, u_r, "j")
    half = h / 2
    q_m = q[:-1] + half * qd[:-1] + half**2 / 2 * qdd[:-1] + half**3 / 6 * qddd
    qd_m = qd[:-1] + half * qdd[:-1] + half**2 / 2 * qddd
    qdd_m = qdd[:-1] + half * qddd
    keep_limits(q_m.T, qd_m.T, qdd_m.T, u_r, "aj")
    opti.minimize(duration)

    t0 = _start_duration(sg, d, lim, vmax)
    u = np.concatenate([[0.0], np.cumsum(fractions)])  # the nodes' times over T0
    um = (u[:-1] + u[1:]) / 2
    opti.set_initial(duration, t0)
    opti.set_initial(q, u**3 * (10 - 15 * u + 6 * u**2))
    opti.set_initial(qd, 30 * u**2 * (1 - u) ** 2 / t0)
    opti.set_initial(qdd, 60 * u * (1 - u) * (1 - 2 * u) / t0**2)
    opti.set_initial(qddd, 60 * (1 - 6 * um + 6 * um**2) / t0**3)
    opti.solver(
        "ipopt",
        {"print_time": False},
        {
            "print_level": 0,
            "sb": "yes",
            "tol": 1e-8,
            "max_iter": 3000,
            # the adaptive barrier update took 5x the iterations of the monotone one on some of the bench's
            # paths (and then the same optimum)
            "mu_strategy": "monotone",
        },
    )
    try:
        sol = opti.solve()
    except RuntimeError as e:
        raise RuntimeError(f"minimum_time: IPOPT found no solution ({opti.stats()['return_status']})") from e
    dur = float(sol.value(duration))
    return Optimum(
        duration=dur,
        t=np.concatenate([[0.0], np.cumsum(dur * fractions)]),
        sigma=s0 + span * np.asarray(sol.value(q), dtype=float),
        sigma_d=span * np.asarray(sol.value(qd), dtype=float),
        sigma_dd=span * np.asarray(sol.value(qdd), dtype=float),
        sigma_ddd=span * np.asarray(sol.value(qddd), dtype=float),
        status=str(opti.stats()["return_status"]),
        iterations=int(opti.stats()["iter_count"]),
    )


def reproduction_optimum(roll, limits, *, intervals: int = 300, jerk: ArrayLike | None = None) -> Optimum:  # type: ignore[no-untyped-def]
    """The jerk-limited minimum-time play of a DMP's reproduction (a ``dmpd.learn.Rollout``) from rest to its
    own 5 % point (where its speed falls below 5 % of its peak after the peak: the segment that
    bench_played's TOPP-RA column times), with the config's ``limits`` (``jerk`` overrides theirs) and the
    path speed at most the taught one."""
    speed = np.linalg.norm(roll.xd, axis=1)
    k_peak = int(speed.argmax())
    k5 = k_peak + int(np.nonzero(speed[k_peak:] < 0.05 * speed.max())[0][0])
    idx = np.arange(0, k5 + 1, 4)
    return minimum_time(
        roll.t[idx],
        roll.x[idx],
        limits.velocity,
        limits.acceleration,
        limits.jerk if jerk is None else jerk,
        xd=roll.xd[idx],
        xdd=roll.xdd[idx],
        intervals=intervals,
    )
