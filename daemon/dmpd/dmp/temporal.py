"""Temporal coupling: slow the DMP's own time so that its velocity and acceleration stay within the limits
while its path stays the one it would take unconstrained.

Notation. The integrator runs the DMP in its *nominal* time sigma (seconds of the requested tau, phase and
transformation system together): x(sigma), x' = dx/dsigma, x'' = d^2x/dsigma^2, per axis i. The arm plays
it in real time t with

    dsigma/dt = r(t),   0 < r <= 1,      tau_eff = tau / r >= tau

so the played path is x(sigma) itself (the same points in the same order), only slower:

    dx/dt     = r x'
    d^2x/dt^2 = r^2 x'' + rdot x',        rdot = dr/dt = (1/2) db/dsigma with b = r^2
    d^3x/dt^3 = r^3 x''' + 3 r rdot x'' + rddot x'

This is the time scaling of a path (Bobrow; Pham's TOPP), here with the path the DMP's own reproduction.
The same effective tau_eff(t) acts on phase and transformation system, as in Dahlin and Karayiannidis,
"Temporal coupling of dynamical movement primitives for constrained velocities and accelerations", IEEE
RA-L 6(2), 2021; instead of their reactive law with a look-ahead, the reproduction ahead is computed (the
DMP is deterministic given its state, goal, tau and obstacles) and the largest admissible b(sigma) on it.

The profile (:func:`max_time_scaling`), on a grid of nominal time with spacing H, per-axis limits V, A, J:

    b_max  = min(1,  min_i (m V_i / |x'_i|)^2,  MVC,  min_i (beta J_i / |x'''_i|)^(2/3))
    MVC    = min_(i<j) mu (A_i |x'_j| + A_j |x'_i|) / |x''_i x'_j - x''_j x'_i|
    |db/dsigma| <= 2 c,    c = kappa min_i (A_i - b max(0, -x''_i sgn x'_i)) / |x'_i|

The acceleration a_i = b x''_i + rdot x'_i is a sum (slowing the time takes away some of the DMP's own
acceleration), so what A bounds is the maximum velocity curve (MVC) of time-optimal path parametrisation:
the b at which the per-axis intervals of rdot stop overlapping. The slope bound is the braking planned
with: rdot |x'_i| <= A_i + b x''_i sgn(x'_i), negative where the DMP brakes harder than A by itself (b
must be lower before: the time faster). It depends on b: ``BRAKE_PASSES`` passes, the first with the slope
taken at b_max, each next at the b of the one before (each safe, as b only goes lower). Each backward pass
``b_k = min(b_max_k, b_{k+1} + 2 c_k H)`` (one reverse cumulative minimum, vectorised) brakes in time
before a curve, a fast stretch or the end of what is known: while the reproduction ahead is still being
computed its last point gets b = 0, so the play can always stop where the knowledge ends. The kinks are
rounded (window minimum, then window mean: never above b) over ``SMOOTH`` points of real time.

Per cycle (:meth:`TemporalCoupling.advance`): look b up at the current sigma (linear in the grid), cap it
by the current velocity (a stale profile), multiply it by the square of the phase-stopping factor
``1 / (1 + a_e e^2)`` (a lagging arm slows the whole DMP, not only its phase). r is C1: each cycle has a
constant rddot, so the command's acceleration ``r^2 x'' + rdot x'`` has no step. The wanted rddot tracks
r* = sqrt(b) critically damped (``ONLINE_RATE`` = omega dt) with r*'s own rate fed forward
(``d r*/dt = (db/dsigma) r / (2 r*)``); then it is clamped so that the command's acceleration at the end of
the cycle, ``r_new^2 x'' + rdot_new x'`` (x', x'' extrapolated to the new sigma), stays within
``ONLINE_ACCEL_SHARE`` of A and changes by at most ``ONLINE_JERK_SHARE`` of J dt (per axis an interval of
rddot, linearised; intersected over the axes), and never makes r faster than wanted above both r* and
its present value (where the DMP brakes harder than A by itself). Advance sigma by the integral of r,
step the integrator at its fixed nominal step (:func:`nominal_step`) until it
is at or past sigma, and evaluate x, x', x'' at sigma by quintic Hermite interpolation between the last
two integrator states (position, velocity and acceleration continuous; ~h^6 for the smooth DMP).

Off the cycle (:meth:`TemporalCoupling.plan_ahead`, called in the idle time after a cycle's command is
sent): the reproduction ahead is computed by a second integrator (the *scout*) started from the running
one's state with a coarse step (``SCOUT_STRIDE`` nominal steps), in slices of ``SCOUT_CHUNK`` points while
the caller's time lasts, over the whole rest of the play, and the profile over all of it from the play on
once it has ``SCOUT_FIRST`` points (a look-ahead ``PLAN_LEAD`` points ahead of the play at most, for
a long motion): the cycle itself only calls :meth:`~TemporalCoupling.advance`
(measured in bench/bench_generator.py).

A requested tau is a lower bound on the duration: r <= tau_nominal / tau (1 unless a tau was put while
playing, :meth:`TemporalCoupling.set_tau`); ``time_scale`` is r over that bound and ``tau_eff`` = tau /
time_scale.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from dmpd.dmp.integrator import Integrator

NOMINAL_STEPS = 100
"""A motion is integrated in at least this many nominal steps (see `nominal_step`)."""
SCOUT_STRIDE = 4
"""Nominal cycles per step of the scout (the reproduction ahead): coarse, it only shapes the speed."""
SCOUT_CHUNK = 8
"""Scout points per slice of the planning (:meth:`TemporalCoupling.plan_ahead`): 32 nominal steps, ~0.2 ms."""
PLAN_POINTS = 128
"""Scout points one call of :meth:`TemporalCoupling.plan_ahead` computes at most (it stops sooner when its
caller's time is up): 3.6 s of nominal time at the default cycle."""
PLAN_LEAD = 256
"""The look-ahead runs at most this many points ahead of the play (7.3 s of nominal time at the default
cycle: the whole rest of a play of a few seconds, settling included); a longer one's is grown again once it
is less than half that ahead, so the planning is bounded per put, not per length of the motion."""
SCOUT_FIRST = 24
"""Scout points a profile needs before it is used (unless the look-ahead is complete with fewer): a shorter
one would brake to its end at once."""
VELOCITY_MARGIN = 0.97
"""The profile keeps the DMP's velocity within this fraction of V (the limiter clips at 0.999 V)."""
MVC_MARGIN = 0.92
"""mu: the profile stays below this fraction of the maximum velocity curve of the acceleration limit (the
online step keeps the command's acceleration within ``ONLINE_ACCEL_SHARE`` of A in any case; 0.8 cost the
bench's loops 1-3 % of their duration for nothing)."""
BRAKE_PASSES = 2
"""Backward passes of the braking bound, the slope of each taken at the b of the one before (the first at
b_max): each is safe (b only goes lower than what its slope was taken at) and closer."""
BRAKE_SHARE = 1.0
"""kappa: the share of the braking headroom the profile plans with (the headroom is already that of
``ONLINE_ACCEL_SHARE`` of A, and the online step keeps the limits)."""
JERK_SHARE = 0.5
"""beta: the share of J given to the leading jerk term r^3 x'''."""
ONLINE_RATE = 0.25
"""omega dt of the critically damped tracking of r_target by rddot (a time constant of 4 cycles)."""
ONLINE_ACCEL_SHARE = 0.9
"""The online step keeps the command's acceleration within this fraction of A."""
ONLINE_JERK_SHARE = 0.8
"""... and its change per cycle within this fraction of J dt (the limiter passes the DMP's state through
while the stream's third differences stay within 0.9 J; the DMP's own jerk within the cycle needs the
rest)."""
SMOOTH = 5
"""Half-width of the erosion-then-average that rounds the profile's kinks: grid points of real time (at
r = 1, 0.14 s), r times that in nominal time."""
SMOOTH_MIN = 2
"""... and at least this many points of nominal time. (It was 4: at r = 0.25 a window of 4 nominal points
is 16 points of real time, and the window's minimum held the play below the profile for 0.2-0.4 s before
and after every slow stretch. At 1, or with SMOOTH 3, the bench's cases gained another 2-5 %, but the
limiter acted in 1-2.5 % of the cycles of the fast plays of tests/test_generator_planning.py near their
end, where the DMP's own jerk is large against its velocity.)"""
MIN_SCALE = 1e-3
"""r never goes below this outside a phase stop (a profile b = 0 only marks the end of the known path)."""


def nominal_step(dt: float, tau: float) -> float:
    """The integrator's step in nominal time: the control cycle, or ``tau / NOMINAL_STEPS`` for a short
    motion (down to dt / 8), so that the interpolation and the look-ahead resolve it."""
    return min(dt, max(dt / 8.0, tau / NOMINAL_STEPS))


def max_time_scaling(
    d1: NDArray[np.float64],
    d2: NDArray[np.float64],
    spacing: float,
    velocity: NDArray[np.float64],
    acceleration: NDArray[np.float64],
    jerk: NDArray[np.float64],
    stop_at_end: bool,
    cap: float = 1.0,
) -> NDArray[np.float64]:
    """The admissible b = r^2 on a grid of nominal time (module docstring).

    ``d1``, ``d2``: (n, 3) x' and x'' at the grid points, ``spacing`` H (s of nominal time); ``stop_at_end``
    gives the last point b = 0 (the path beyond it is not known yet); ``cap``: b's bound (the requested tau's,
    see :meth:`TemporalCoupling.set_tau`). Returns b, (n,); the online step speeds up from the
    play's own b within the exact limits, so there is no forward pass.
    """
    n = d1.shape[0]

    def axis_min(q: NDArray[np.float64]) -> NDArray[np.float64]:  # three columns: faster than .min(axis=1)
        return np.minimum(np.minimum(q[:, 0], q[:, 1]), q[:, 2])

    speed = np.abs(d1)
    np.maximum(speed, 1e-12, out=speed)
    b = axis_min(VELOCITY_MARGIN * velocity / speed)
    b *= b
    np.minimum(b, cap, out=b)
    # The acceleration a_i = b x''_i + rdot x'_i: some rdot keeps every axis within A only while the
    # per-axis intervals of rdot overlap, for each pair of axes (i, j)
    #     b <= (A_i |x'_j| + A_j |x'_i|) / |x''_i x'_j - x''_j x'_i|
    # (for x'_i = 0 this is b <= A_i / |x''_i|): the maximum velocity curve of time-optimal path
    # parametrisation, with a margin.
    for i, j in ((0, 1), (0, 2), (1, 2)):
        cross = np.abs(d2[:, i] * d1[:, j] - d2[:, j] * d1[:, i])
        np.maximum(cross, 1e-12, out=cross)
        mvc = acceleration[i] * speed[:, j] + acceleration[j] * speed[:, i]
        mvc *= MVC_MARGIN
        mvc /= cross
        np.minimum(b, mvc, out=b)
    if n > 2:
        d3 = np.empty_like(d2)
        d3[1:-1] = d2[2:] - d2[:-2]
        d3[1:-1] /= 2.0 * spacing
        d3[0], d3[-1] = d3[1], d3[-2]
        np.abs(d3, out=d3)
        np.maximum(d3, 1e-12, out=d3)
        np.minimum(b, axis_min(JERK_SHARE * jerk / d3) ** (2.0 / 3.0), out=b)
    # Braking (rdot < 0) per axis: a_i = b x''_i + rdot x'_i stays >= -A_i along the motion while
    # rdot |x'_i| <= A_i - b x''_i sgn(x'_i)... written with the DMP's own deceleration along the axis,
    # d_i = max(0, -x''_i sgn(x'_i)):  rdot |x'_i| <= A_i - b d_i  (the braking left at b; negative where
    # the DMP brakes harder than A by itself: there b must already be lower, the time faster). The slope
    # bound depends on b: a pass with the slope taken at a b above its result is safe. So: a pass at
    # b_max (safe), one at its result (optimistic), one at that result (safe again, and closer).
    against = -d2 * np.sign(d1)
    np.maximum(against, 0.0, out=against)
    inv_speed = 1.0 / speed
    # Where the DMP decelerates along an axis faster than A by itself, only a faster time (rdot > 0) would
    # keep that axis within A, and a faster time decelerates harder still: b d_i <= A_i keeps rdot = 0
    # enough, and every braking slope below >= 0.
    reach = ONLINE_ACCEL_SHARE * acceleration
    np.minimum(b, axis_min(reach / np.maximum(against, 1e-12)), out=b)
    if stop_at_end:
        b[-1] = 0.0
    b_max = b
    rise = np.empty(n)
    rise[0] = 0.0
    at = b_max
    for _ in range(BRAKE_PASSES):
        headroom = reach - at[:, None] * against
        np.maximum(headroom, 0.0, out=headroom)
        slope = axis_min(headroom * inv_speed)
        slope *= 2.0 * BRAKE_SHARE
        np.cumsum(slope[:-1], out=rise[1:])
        rise *= spacing
        # backward pass b_k = min(b_k, b_{k+1} + 2 c_k H) as one reverse cumulative minimum
        b = b_max + rise
        b = np.minimum.accumulate(b[::-1])[::-1]
        b -= rise
        np.maximum(b, 0.0, out=b)
        at = b
    w = int(SMOOTH)
    if n > 2 * w + 1:
        # Where braking meets speeding up, rdot (so the acceleration rdot x') would jump: round the kinks by
        # the mean over a window of the window minimum, which is <= b at the window centre. The window is
        # SMOOTH points of *real* time: r SMOOTH points of nominal time (at least 1).
        half = np.sqrt(b)
        half *= w
        np.clip(half, SMOOTH_MIN, w, out=half)
        half = half.astype(np.intp)
        padded = np.concatenate([np.full(w, b[0]), b, np.full(w, b[-1])])
        eroded = b.copy()
        for k in range(1, w + 1):
            reach = half >= k
            np.minimum(eroded, np.where(reach, padded[w + k : w + k + n], np.inf), out=eroded)
            np.minimum(eroded, np.where(reach, padded[w - k : w - k + n], np.inf), out=eroded)
        cum = np.concatenate([np.full(w, eroded[0]), eroded, np.full(w, eroded[-1])]).cumsum()
        cum = np.concatenate([[0.0], cum])
        idx = np.arange(n) + w
        mean = (cum[idx + half + 1] - cum[idx - half]) / (2 * half + 1)
        np.minimum(b, mean, out=b)
    return b


def hermite5_weights(w: NDArray[np.float64], lam: float, h: float) -> None:
    """Fill ``w`` (3, 6) with the quintic Hermite weights at ``lam`` in [0, 1] over a segment of length h:
    rows value, first and second derivative; columns x_a, x'_a, x''_a, x_b, x'_b, x''_b."""
    l2 = lam * lam
    l3 = l2 * lam
    l4 = l3 * lam
    l5 = l4 * lam
    h2 = h * h
    w[0, 0] = 1.0 - 10.0 * l3 + 15.0 * l4 - 6.0 * l5
    w[0, 1] = h * (lam - 6.0 * l3 + 8.0 * l4 - 3.0 * l5)
    w[0, 2] = h2 * (0.5 * l2 - 1.5 * l3 + 1.5 * l4 - 0.5 * l5)
    w[0, 3] = 10.0 * l3 - 15.0 * l4 + 6.0 * l5
    w[0, 4] = h * (-4.0 * l3 + 7.0 * l4 - 3.0 * l5)
    w[0, 5] = h2 * (0.5 * l3 - l4 + 0.5 * l5)
    w[1, 0] = (-30.0 * l2 + 60.0 * l3 - 30.0 * l4) / h
    w[1, 1] = 1.0 - 18.0 * l2 + 32.0 * l3 - 15.0 * l4
    w[1, 2] = h * (lam - 4.5 * l2 + 6.0 * l3 - 2.5 * l4)
    w[1, 3] = (30.0 * l2 - 60.0 * l3 + 30.0 * l4) / h
    w[1, 4] = -12.0 * l2 + 28.0 * l3 - 15.0 * l4
    w[1, 5] = h * (1.5 * l2 - 4.0 * l3 + 2.5 * l4)
    w[2, 0] = (-60.0 * lam + 180.0 * l2 - 120.0 * l3) / h2
    w[2, 1] = (-36.0 * lam + 96.0 * l2 - 60.0 * l3) / h
    w[2, 2] = 1.0 - 9.0 * lam + 18.0 * l2 - 10.0 * l3
    w[2, 3] = (60.0 * lam - 180.0 * l2 + 120.0 * l3) / h2
    w[2, 4] = (-24.0 * lam + 84.0 * l2 - 60.0 * l3) / h
    w[2, 5] = 3.0 * lam - 12.0 * l2 + 10.0 * l3


class TemporalCoupling:
    """Plays an :class:`Integrator` in real time with the time scaling of the module docstring.

    ``integ``: the running integrator (stepped here at its own cycle ``integ.dt``; do not step it
    elsewhere); ``scout``: a second integrator of the same motion (any state; it is overwritten).
    ``velocity``, ``acceleration``, ``jerk``: per-axis limits. ``horizon``: nominal seconds the scout
    computes at most (the profile beyond is its last value).

    After :meth:`restart` (a play started, its goal, tau or obstacles changed) each :meth:`advance`
    returns nothing and updates ``x``, ``v`` (dx/dt), ``a`` (d^2x/dt^2) in place: the state to command.
    """

    def __init__(
        self,
        integ: Integrator,
        scout: Integrator,
        velocity: tuple[float, float, float],
        acceleration: tuple[float, float, float],
        jerk: tuple[float, float, float],
        horizon: float,
    ) -> None:
        self.integ = integ
        self.scout = scout
        self._V = np.asarray(velocity, dtype=float)
        self._A = np.asarray(acceleration, dtype=float)
        self._J = np.asarray(jerk, dtype=float)
        self._A_list = [float(c) for c in acceleration]
        self._V_list = [float(c) for c in velocity]
        self._J_list = [float(c) for c in jerk]
        self._h = integ.dt
        self._H = SCOUT_STRIDE * self._h
        cap = math.ceil(horizon / self._H) + 2
        self._d1 = np.zeros((cap, 3))
        self._d2 = np.zeros((cap, 3))
        self._n = 0  # scout points recorded
        self._scout_done = False
        self._origin = 0.0  # nominal time of scout point 0
        self._b = np.ones(1)  # the profile in use
        self._b_origin = 0.0
        self._b_spacing = self._H
        self._stale = False  # points or a bound came since the profile in use was computed
        self._growing = False  # the look-ahead is being grown to PLAN_LEAD points ahead of the play
        self._tau_nominal = integ.tau
        self._r_cap = 1.0
        self._pending = False  # a restarted scout (or a new bound) whose profile is not in use yet
        self._pending_cycles = 0  # advance() calls since the put that made it pending
        self.plans = 0  # puts (and starts) whose profile came into use
        self.plan_cycles = 0  # of the last one: cycles played on the old profile after the put (1: the next)
        # the last two integrator states (rows x, x', x'' each) and their nominal times
        self._seg = np.zeros((6, 3))
        self._w = np.zeros((3, 6))
        self._out = np.zeros((3, 3))
        self._sigma_a = 0.0
        self._sigma = 0.0
        self.r = 1.0
        self.x = self._out[0]
        self.d1 = self._out[1]  # dx/dsigma
        self.d2 = self._out[2]
        self.v = np.zeros(3)
        self.a = np.zeros(3)
        self._rdot = 0.0

    # -- (re)starting --------------------------------------------------------------------------------------
    def begin(self, r0: float = 1.0) -> None:
        """A new play on ``integ`` (just started, at nominal time 0): the segment, the scout, the profile.
        ``r0``: the time scale it starts with: 1 when the arm is taken over at speed (the velocity carries
        on), 0 from rest (r then rises within the limits: the DMP's initial acceleration is no step)."""
        integ = self.integ
        self._sigma = integ.t
        self._sigma_a = integ.t
        seg = self._seg
        seg[0], seg[1], seg[2] = integ.x, integ.xd, integ.xdd
        seg[3], seg[4], seg[5] = integ.x, integ.xd, integ.xdd
        self._out[:] = seg[:3]
        self._tau_nominal = integ.tau
        self._r_cap = 1.0
        self.r = max(r0, MIN_SCALE)
        self._rdot = 0.0
        self._b = np.zeros(1)  # from rest: held (r at its floor) until plan_ahead's first profile
        self._b_origin = integ.t
        self.restart(first=r0 > 0.0)
        np.multiply(self.d1, self.r, out=self.v)
        self.a[:] = 0.0

    def restart(self, first: bool = False) -> None:
        """The reproduction ahead changed (goal, obstacles): start the scout again from ``integ``. Here only
        the scout's start is copied (a put costs its cycle a state copy); the look-ahead and its profile are
        computed by :meth:`plan_ahead`, off the cycle, while the profile in use until then (the velocity cap
        of :meth:`advance` guards a stale one) keeps the play going. With ``first`` (a play taken over at
        speed, ``r0 > 0``: it needs a profile in its first cycle) the first ``SCOUT_FIRST`` points and their
        profile are computed at once."""
        self.scout.copy_state_from(self.integ)
        self._origin = self.integ.t
        self._n = 0
        self._scout_done = False
        self._record()
        self._pending = True
        self._pending_cycles = 0
        self._growing = True
        if first:
            self._scout(SCOUT_FIRST)
            self._profile()

    def _record(self) -> None:
        s = self.scout
        self._d1[self._n] = s.xd
        self._d2[self._n] = s.xdd
        self._n += 1
        self._stale = True

    def _scout(self, steps: int) -> None:
        s, cap = self.scout, self._d1.shape[0]
        for _ in range(steps):
            if self._scout_done:
                return
            s.step(0.0, self._H)
            self._record()
            if self._n >= cap or (s.progress >= 1.0 and s.finished):
                self._scout_done = True

    def _profile(self) -> None:
        """The profile over the whole look-ahead from just behind the play's sigma (the part played is not
        needed); while the look-ahead does not reach the end of the play its last point gets b = 0 (the
        play can stop where the knowledge ends)."""
        n = self._n
        start = int((self._sigma - self._origin) / self._H) - 1
        start = 0 if start < 0 else (n - 1 if start > n - 1 else start)
        b = max_time_scaling(
            self._d1[start:n],
            self._d2[start:n],
            self._H,
            self._V,
            self._A,
            self._J,
            not self._scout_done,
            self._r_cap * self._r_cap,
        )
        self._b = b
        self._b_origin = self._origin + start * self._H
        if self._pending:
            self.plans += 1
            self.plan_cycles = self._pending_cycles
        self._pending = False
        self._stale = False

    def plan_ahead(self, more_time: Callable[[], bool], points: int = PLAN_POINTS) -> None:
        """The planning, off the cycle (the generator calls it in the idle time after a cycle's command is
        sent): the look-ahead grown in slices of ``SCOUT_CHUNK`` points (at most ``points``) while
        ``more_time()`` says the next deadline is far enough, up to ``PLAN_LEAD`` points ahead of the play
        (again once less than half that is left), then its profile, once it has ``SCOUT_FIRST`` points or is
        complete. Nothing to do once the profile covers the whole play (:attr:`planned`)."""
        lead = self._n - int((self._sigma - self._origin) / self._H)
        if lead < PLAN_LEAD // 2:
            self._growing = True
        done = 0
        while self._growing and not self._scout_done and done < points and more_time():
            self._scout(SCOUT_CHUNK)
            done += SCOUT_CHUNK
            lead += SCOUT_CHUNK
            if lead >= PLAN_LEAD:
                self._growing = False
        if self._stale and (self._scout_done or self._n >= SCOUT_FIRST) and more_time():
            self._profile()

    @property
    def planned(self) -> bool:
        """The profile in use covers the whole rest of the play and is up to date (no planning left)."""
        return self._scout_done and not (self._stale or self._pending)

    @property
    def pending(self) -> bool:
        """A goal, tau or obstacle put (or the start) whose profile is not in use yet."""
        return self._pending

    # -- one cycle -----------------------------------------------------------------------------------------
    def _lookup(self, sigma: float) -> tuple[float, float]:
        """Profile b and its slope db/dsigma at nominal time sigma (linear between grid points)."""
        b = self._b
        f = (sigma - self._b_origin) / self._b_spacing
        last = b.shape[0] - 1
        if f <= 0.0:
            return float(b[0]), 0.0
        if f >= last:
            return float(b[last]), 0.0
        k = int(f)
        b0 = float(b[k])
        rise = float(b[k + 1]) - b0
        return b0 + (f - k) * rise, rise / self._b_spacing

    def advance(self, elapsed: float, stop_factor: float = 1.0) -> None:
        """Advance real time by ``elapsed`` s; ``stop_factor`` in (0, 1] is the phase-stopping slow-down."""
        integ, seg = self.integ, self._seg
        if self._pending:
            self._pending_cycles += 1
        b_target, b_slope = self._lookup(self._sigma)
        d1, d2 = self.d1, self.d2
        # the velocity right now must stay within V whatever the profile (a stale one after a change)
        for i in range(3):
            d = abs(float(d1[i]))
            if d > 1e-12:
                cap = self._V_list[i] * VELOCITY_MARGIN / d
                if cap * cap < b_target:
                    b_target, b_slope = cap * cap, 0.0
        r_cap = self._r_cap
        if b_target > r_cap * r_cap:  # the profile of a tau put a moment ago is not in use yet
            b_target, b_slope = r_cap * r_cap, 0.0
        factor2 = stop_factor * stop_factor
        b_target *= factor2
        r, rdot = self.r, self._rdot
        r_target = math.sqrt(b_target)
        # r is C1 (rdot continuous, rddot constant over a cycle): the command's acceleration b x'' + rdot x'
        # has no step. rddot follows r_target critically damped, with the target's own rate fed forward
        # (d sqrt(b(sigma)) / dt = (db/dsigma) r / (2 sqrt(b))).
        rdot_target = b_slope * factor2 * r / (2.0 * r_target) if r_target > 1e-9 else 0.0
        w = ONLINE_RATE / elapsed
        rddot_want = w * w * (r_target - r) + 2.0 * w * (rdot_target - rdot)
        # The command's acceleration at the end of the cycle as a function of rddot (linearised):
        # a_i = r_new^2 x''_i + rdot_new x'_i with r_new = r + rdot dt + rddot dt^2 / 2, rdot_new = rdot +
        # rddot dt and x', x'' extrapolated to where sigma will be. It must stay within A and change by at
        # most J dt from this cycle's command (that jerk itself changing by a bounded step): per axis an
        # interval of rddot, intersected over the axes.
        dt = elapsed
        half_dt2 = 0.5 * dt * dt
        r_cont = r + rdot * dt
        lo_a, hi_a = lo_j, hi_j = -math.inf, math.inf
        step = r * dt
        for i in range(3):
            v1 = float(d1[i])
            v2 = float(d2[i])
            v3 = (float(seg[5, i]) - float(seg[2, i])) / self._h
            v1n = v1 + v2 * step
            v2n = v2 + v3 * step
            slope = 2.0 * r_cont * v2n * half_dt2 + v1n * dt
            if -1e-12 < slope < 1e-12:
                continue
            a_cont = r_cont * r_cont * v2n + rdot * v1n
            a_prev = float(self.a[i])
            jump = ONLINE_JERK_SHARE * self._J_list[i] * dt
            reach = ONLINE_ACCEL_SHARE * self._A_list[i]
            # the jerk bound, then the acceleration bound, each as an interval of rddot
            for low, high, is_jerk in (
                (a_prev - jump - a_cont, a_prev + jump - a_cont, True),
                (-reach - a_cont, reach - a_cont, False),
            ):
                if slope < 0.0:
                    low, high = high / slope, low / slope
                else:
                    low, high = low / slope, high / slope
                if is_jerk:
                    lo_j = low if low > lo_j else lo_j
                    hi_j = high if high < hi_j else hi_j
                else:
                    lo_a = low if low > lo_a else lo_a
                    hi_a = high if high < hi_a else hi_a
        lo = lo_a if lo_a > lo_j else lo_j
        hi = hi_a if hi_a < hi_j else hi_j
        rddot = hi if rddot_want > hi else (lo if rddot_want < lo else rddot_want)
        # Where the bounds conflict (the DMP's own jerk beyond the online share on an axis where rddot
        # hardly acts: x' near 0 with x'' large), the wanted rddot within the acceleration bound is taken:
        # chasing the jerk bound there drove rdot ever more negative and the time to a stop within a few
        # cycles (seen after a goal put, the limiter then acting in 4 % of a play). Where they would make r
        # faster than wanted to above both the target and the present scale (the DMP braking harder than A
        # by itself asks for a faster time, rdot x' against b x'', which ends at r = 1 with more braking
        # still), the jerk bound alone is kept: the acceleration then goes a little past the online share.
        # The limiter is the net for both.
        if lo > hi:
            rddot = hi_a if rddot_want > hi_a else (lo_a if rddot_want < lo_a else rddot_want)
        if lo_a > rddot_want and rddot > rddot_want and r_cont + rddot * half_dt2 > max(r, r_target):
            # the acceleration bound asks for a faster time above the target: keep the jerk bound only
            rddot = hi_j if rddot_want > hi_j else (lo_j if rddot_want < lo_j else rddot_want)
        r_new = r_cont + rddot * half_dt2
        rdot_new = rdot + rddot * dt
        floor = MIN_SCALE * stop_factor
        if r_new > r_cap and r_new > r:  # safety only: the target never exceeds the bound
            r_new, rdot_new = (r if r > r_cap else r_cap), 0.0
        elif r_new < floor:
            r_new, rdot_new = floor, 0.0
        self._sigma += (r + (0.5 * rdot + rddot * dt / 6.0) * dt) * dt
        b_new = r_new * r_new
        self._rdot = rdot_new
        self.r = r_new
        h = self._h
        while integ.t < self._sigma - 1e-12:
            seg[0], seg[1], seg[2] = seg[3], seg[4], seg[5]
            self._sigma_a = integ.t
            integ.step(0.0)
            seg[3], seg[4], seg[5] = integ.x, integ.xd, integ.xdd
        lam = (self._sigma - self._sigma_a) / h
        lam = 0.0 if lam < 0.0 else (1.0 if lam > 1.0 else lam)
        hermite5_weights(self._w, lam, h)
        np.dot(self._w, seg, out=self._out)
        np.multiply(self.d1, r_new, out=self.v)
        np.multiply(self.d2, b_new, out=self.a)
        for i in range(3):
            self.a[i] += rdot_new * float(self.d1[i])

    # -- read-outs -----------------------------------------------------------------------------------------
    @property
    def sigma(self) -> float:
        """Nominal time played so far (s of the integrator's own time)."""
        return self._sigma

    def set_tau(self, tau: float) -> None:
        """A new requested duration while playing. A DMP's tau is a time scaling of one and the same path
        (phase, transformation system and goal filter all run in t / tau), so the integrator keeps its
        nominal tau and only r's bound changes, to ``tau_nominal / tau`` (above 1 for a shorter tau): r then
        moves there within the limits like any other change of the profile, with no step in the command's
        velocity or acceleration and no new look-ahead (the path ahead is the same)."""
        self._r_cap = self._tau_nominal / tau
        self._pending = True
        self._pending_cycles = 0
        self._stale = True  # the profile with the new bound at the next plan_ahead

    @property
    def tau(self) -> float:
        """The requested duration (s): the integrator's nominal tau, or the last :meth:`set_tau`."""
        return self._tau_nominal / self._r_cap

    @property
    def time_scale(self) -> float:
        """r relative to the requested tau, in (0, 1]: 1 plays at the requested tau."""
        return self.r / self._r_cap
