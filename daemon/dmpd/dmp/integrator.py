"""Online integration of a DMP, one call per control cycle, allocating nothing per step.

State per dimension: position x and velocity xd = dx/dt (= v / tau). With the input

    u = K (g - (g - x0) s + f(s)) + p(x, v)

the transformation system is linear in (x, xd):  ``ddx = (u - K x - D tau xd) / tau^2``. Over one cycle
of length h the phase follows its exact solution ``s1 = s0 exp(-alpha h / (tau (1 + a_e e^2)))`` (the
tracking error e is held over the cycle), the goal filter its exact solution, and u is taken linear in
time between its values at the two ends of the cycle (first-order hold). The goal filter is critically
damped, second order, with w = alpha_g / tau: ``d^2e/dt^2 = -w^2 e - 2 w de/dt`` for ``e = g - g_target``,
so over a cycle

    e1 = exp(-w h) ((1 + w h) e0 + h e0'),   e1' = exp(-w h) (-w^2 h e0 + (1 - w h) e0')

and a new target (``set_goal``) leaves g and dg/dt continuous: the DMP's acceleration K (g - x) / tau^2 + ...
and its jerk, K dg/dt / tau^2 + ..., do not step (with a first-order filter dg/dt jumped to w (g_target - g)
at the put, a step in the jerk). The linear system is then solved exactly:

    [x1, xd1] = Phi [x0, xd0] + Gamma_a u0 + Gamma_b (u1 - u0) / h,

with Phi, Gamma_a, Gamma_b read off ``expm(h [[A, B, 0], [0, 0, 1], [0, 0, 0]])``. The only error left is
the curvature of u within one cycle (O(h^2) globally, tiny because u varies on the basis time scale); it
is measured against a 0.1 ms reference in bench/bench_dmp.py. The phase is a state, never recomputed
from elapsed time, so phase stopping and tau changes compose.

Everything one cycle needs is packed into one vector
``V = [x, xd, xdd, u, psi', s(x0-g), g_target, e, e', p/K]`` (``psi' = s psi / sum psi``,
``e = g - g_target``, ``e'`` its rate, which G does not read): the inputs at the end of the cycle are
written into V (psi' and s (x0 - g) side by side, so that one product with a scale vector normalises
both), then one matrix product ``G V`` gives the new x, xd, xdd and u, copied back into V's head (x, xd,
xdd are views of it). A change of tau or dt loads G for the new pair; the first time a pair is seen it is
computed (that call allocates), then it is kept.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dmpd.dmp.coupling import ObstacleField
from dmpd.dmp.forcing import EXPONENT_CUT

DEFAULT_DT = 0.0071  # MELFA CRn-500 real-time cycle, seconds
DISCRETISATION_CACHE = 16  # (tau, dt) pairs whose discretisation is kept
PHASE_FLOOR = 1e-300
"""The phase never goes below this. Held in SETTLING by goal puts, or after a long late wake-up, the decay
``exp(-alpha h / tau)`` would otherwise underflow s to exactly 0 (then ``ln s`` raises); at 1e-300 the forcing
term ``s f`` is already zero to any precision, so the floor changes nothing else."""


def _expm(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Matrix exponential by scaling and squaring with a Taylor series (small, well-scaled matrices)."""
    norm = float(np.abs(a).sum(axis=1).max())
    squarings = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    scaled = a / 2.0**squarings
    result = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, 18):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def discretise(K: float, D: float, tau: float, h: float) -> NDArray[np.float64]:
    """Exact first-order-hold map ``(x0, xd0, u0, u1) -> (x1, xd1, xdd1)`` for one dimension, shape (3, 4)."""
    aug = np.zeros((4, 4))
    aug[0, 1] = 1.0
    aug[1, 0] = -K / tau**2
    aug[1, 1] = -D / tau
    aug[1, 2] = 1.0 / tau**2
    aug[2, 3] = 1.0
    e = _expm(aug * h)
    m = np.zeros((3, 4))
    m[:2, :2] = e[:2, :2]
    m[:2, 2] = e[:2, 2] - e[:2, 3] / h
    m[:2, 3] = e[:2, 3] / h
    m[2] = -K / tau**2 * m[0] - D / tau * m[1]
    m[2, 3] += 1.0 / tau**2
    return m


def _vector(value: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {n} numbers, got {value!r}") from None
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {arr.shape}")
    values = arr.tolist()
    if not all(map(math.isfinite, values)):  # a few Python floats: cheaper than np.isfinite and np.all
        raise ValueError(f"{name}: must be finite, got {values}")
    return arr.copy()


def _finite(value: float, name: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a number, got {value!r}") from None
    if not math.isfinite(out):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return out


def _positive(value: float, name: str) -> float:
    out = _finite(value, name)
    if not out > 0.0:
        raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
    return out


class _Slots:
    """Named views into the packed cycle vector (see the module docstring)."""

    __slots__ = ("buf", "e", "filter", "gt", "head", "pk", "psi", "scaled", "sd", "u")

    def __init__(self, n: int, m: int) -> None:
        self.buf = np.zeros(9 * n + m)
        self.head = self.buf[: 4 * n]
        self.u = self.buf[3 * n : 4 * n]
        self.psi = self.buf[4 * n : 4 * n + m]
        self.sd = self.buf[4 * n + m : 5 * n + m]
        self.scaled = self.buf[4 * n : 5 * n + m]  # psi and sd: scaled by one product per cycle
        self.gt = self.buf[5 * n + m : 6 * n + m]
        self.e = self.buf[6 * n + m : 7 * n + m]
        self.filter = self.buf[6 * n + m : 8 * n + m].reshape(2, n)  # the goal filter's e and de/dt
        self.pk = self.buf[8 * n + m : 9 * n + m]


class Integrator:
    """Steps a learned motion online; see docs/ARCHITECTURE.md ("Online integrator").

    ``motion`` needs ``weights (n, M)``, ``K (n,)``, ``D (n,)``, ``alpha``, ``basis``, ``x0``, ``g``, ``tau``.

    Keyword parameters: ``goal_rate`` alpha_g of the goal filter ``tau dg/dt = alpha_g (g_target - g)``;
    ``a_e`` (m^-2) of phase stopping; ``gamma``, ``beta``, ``obstacle_range`` of the obstacle term;
    ``position_tolerance`` (m) and ``velocity_tolerance`` (m/s) that define `finished` once the phase has
    run its course (progress 1).
    """

    def __init__(
        self,
        motion: Any,
        dt: float = DEFAULT_DT,
        *,
        goal_rate: float = 12.0,
        a_e: float = 1.0e4,
        gamma: float = 1000.0,
        beta: float = 20.0 / math.pi,
        obstacle_range: float | None = None,
        position_tolerance: float = 5e-4,
        velocity_tolerance: float = 1e-3,
    ) -> None:
        w = np.asarray(motion.weights, dtype=float)
        if w.ndim != 2:
            raise ValueError(f"motion.weights: expected (n_dims, n_bases), got shape {w.shape}")
        n, m = w.shape
        self._n, self._m = n, m
        self._K = _vector(motion.K, n, "motion.K")
        self._D = _vector(motion.D, n, "motion.D")
        self._alpha = _positive(motion.alpha, "motion.alpha")
        self._motion_tau = _positive(motion.tau, "motion.tau")
        self._motion_x0 = _vector(motion.x0, n, "motion.x0")
        self._motion_g = _vector(motion.g, n, "motion.g")
        centres = np.asarray(motion.basis.centres, dtype=float)
        widths = np.asarray(motion.basis.widths, dtype=float)
        if centres.shape != (m,) or widths.shape != (m,):
            raise ValueError(f"motion.basis: {centres.size} centres for {m} weights per dimension")
        self._dt = _positive(dt, "dt")
        self._goal_rate = _positive(goal_rate, "goal_rate")
        self._a_e = _finite(a_e, "a_e")
        if self._a_e < 0.0:
            raise ValueError(f"a_e: must be finite and >= 0, got {a_e!r}")
        self._gamma, self._beta = _finite(gamma, "gamma"), _finite(beta, "beta")
        self._obstacle_range = None if obstacle_range is None else _positive(obstacle_range, "obstacle_range")
        self._pos_tol = _positive(position_tolerance, "position_tolerance")
        self._vel_tol = _positive(velocity_tolerance, "velocity_tolerance")

        # exponent of psi_i as a polynomial in s: -h c^2 + 2 h c s - h s^2
        self._poly = np.stack([-widths * centres**2, 2.0 * widths * centres, -widths], axis=1)
        self._q = np.ones(3)
        self._c_min = float(centres.min())
        self._exponent = np.zeros(m)
        self._exponent_cut = np.full((), EXPONENT_CUT)
        self._ones_row = np.ones((1, m))
        self._psi_sum = np.zeros(1)
        # the factors of psi (s / sum psi) and of x0 - g (s), filled per cycle: one product scales both
        self._scale = np.zeros(m + n)
        self._scale_psi = self._scale[:m]
        self._scale_sd = self._scale[m:]
        # the goal filter's exact map of (e, de/dt) over one cycle, and its result
        self._goal_map = np.eye(2)
        self._filter_out = np.zeros((2, n))

        self._kw = self._K[:, None] * w  # K_d w_di
        self._G = np.zeros((4 * n, 9 * n + m))
        self._discretisations: dict[
            tuple[float, float], tuple[NDArray[np.float64], float, NDArray[np.float64]]
        ] = {}
        self._v = _Slots(n, m)
        self._out = np.zeros(4 * n)
        self.x = self._v.buf[:n]
        self.xd = self._v.buf[n : 2 * n]
        self.xdd = self._v.buf[2 * n : 3 * n]
        self._g_target = self._motion_g.copy()
        self._x0 = self._motion_x0.copy()
        self._x0_minus_gt = np.zeros(n)
        self._field = ObstacleField(np.zeros((0, 3)))
        self._v_scaled = np.zeros(n)
        self._p = np.zeros(n)
        self._tau0 = np.zeros(())
        self._err_row = np.zeros((1, n))
        self._err = self._err_row[0]
        self._xd_row = self._v.buf[n : 2 * n].reshape(1, n)
        self._norm2 = np.zeros(1)
        self._s = 1.0
        self._t = 0.0
        self._tau = self._motion_tau
        self.start()

    # -- configuration -------------------------------------------------------------------------------------
    def _discretise(self) -> None:
        """Load G, the phase decay and the goal filter's map for the current tau and dt.

        Computed once per (tau, dt) and kept (the last `DISCRETISATION_CACHE` of them): the generator steps
        2 dt after a missed cycle and dt again after it, and each expm costs ~30 times a step."""
        key = (self._tau, self._dt)
        cached = self._discretisations.get(key)
        if cached is None:
            if len(self._discretisations) >= DISCRETISATION_CACHE:
                del self._discretisations[next(iter(self._discretisations))]
            cached = self._discretisations[key] = self._compute_discretisation()
        G, decay, goal_map = cached
        np.copyto(self._G, G)
        self._decay = decay
        self._tau0.fill(self._tau)
        np.copyto(self._goal_map, goal_map)

    def _compute_discretisation(self) -> tuple[NDArray[np.float64], float, NDArray[np.float64]]:
        """G, the phase decay ``exp(-alpha dt / tau)`` and the goal filter's exact map of (e, de/dt) over
        one cycle for the current tau, dt (module docstring)."""
        n, m = self._n, self._m
        G = np.zeros_like(self._G)
        psi0, sd0, gt0, e0, pk0 = 4 * n, 4 * n + m, 5 * n + m, 6 * n + m, 8 * n + m
        for d in range(n):
            md = discretise(self._K[d], self._D[d], self._tau, self._dt)
            rows = [(k * n + d, md[k]) for k in range(3)] + [(3 * n + d, np.array([0.0, 0.0, 0.0, 1.0]))]
            for row, coef in rows:
                G[row, d] = coef[0]
                G[row, n + d] = coef[1]
                G[row, 3 * n + d] = coef[2]
                G[row, psi0 : psi0 + m] = coef[3] * self._kw[d]
                for col in (gt0, e0, sd0, pk0):
                    G[row, col + d] = coef[3] * self._K[d]
        decay = math.exp(-self._alpha * self._dt / self._tau)
        w, h = self._goal_rate / self._tau, self._dt
        goal_map = math.exp(-w * h) * np.array([[1.0 + w * h, h], [-w * w * h, 1.0 - w * h]])
        return G, decay, goal_map

    def _inputs(self, slots: _Slots, s: float) -> None:
        """Fill psi', s (x0 - g) and p/K of ``slots`` for phase ``s`` (its e must already be set).

        Reads the state x, xd still in ``slots`` (the obstacle term uses the start of the cycle)."""
        s_eval = s if s > self._c_min else self._c_min
        q, exponent, psi_sum = self._q, self._exponent, self._psi_sum
        q[1] = s_eval
        q[2] = s_eval * s_eval
        np.dot(self._poly, q, out=exponent)
        np.maximum(exponent, self._exponent_cut, out=exponent)  # as `activations` does
        np.exp(exponent, out=slots.psi)
        np.dot(self._ones_row, slots.psi, out=psi_sum)
        np.subtract(self._x0_minus_gt, slots.e, out=slots.sd)
        self._scale_psi.fill(s / psi_sum[0])
        self._scale_sd.fill(s)
        np.multiply(slots.scaled, self._scale, out=slots.scaled)  # psi' = s psi / sum psi, s (x0 - g)
        if self._field.count:
            np.multiply(self.xd, self._tau0, out=self._v_scaled)
            self._field.term(self.x, self._v_scaled, self._p)
            np.divide(self._p, self._K, out=slots.pk)

    def start(
        self,
        x0: ArrayLike | None = None,
        v0: ArrayLike | None = None,
        goal: ArrayLike | None = None,
        tau: float | None = None,
    ) -> None:
        """Begin at ``x0`` (default motion.x0) with velocity ``v0`` (m/s, default rest), towards ``goal``
        (default motion.g, unfiltered) over ``tau`` seconds (default motion.tau). Phase 1, t = 0.

        ``x0`` is also the start that the ``(g - x0) s`` term refers to; sequencing passes the previous
        motion's x and xd here.
        """
        n = self._n
        x0_arr = self._motion_x0 if x0 is None else _vector(x0, n, "x0")
        v0_arr = np.zeros(n) if v0 is None else _vector(v0, n, "v0")
        goal_arr = self._motion_g if goal is None else _vector(goal, n, "goal")
        tau_val = self._motion_tau if tau is None else _positive(tau, "tau")
        self._tau = tau_val
        self._discretise()
        np.copyto(self._x0, x0_arr)
        np.copyto(self._g_target, goal_arr)
        np.subtract(self._x0, self._g_target, out=self._x0_minus_gt)
        self._s, self._t = 1.0, 0.0
        v = self._v
        v.buf[:] = 0.0
        v.gt[:] = goal_arr
        np.copyto(self.x, x0_arr)
        np.copyto(self.xd, v0_arr)
        self._inputs(v, 1.0)
        np.dot(self._G[3 * n :], v.buf, out=v.u)
        self.xdd[:] = (v.u - self._K * x0_arr - self._D * tau_val * v0_arr) / tau_val**2

    def set_goal(self, g: ArrayLike) -> None:
        """New target of the goal filter; the DMP's goal follows it from its current value and rate (both
        continuous: the DMP's acceleration and jerk do not step)."""
        new = _vector(g, self._n, "goal")
        v = self._v
        np.add(self._g_target, v.e, out=v.e)  # the current goal, in place
        np.subtract(v.e, new, out=v.e)
        np.copyto(self._g_target, new)
        np.copyto(v.gt, new)
        np.subtract(self._x0, new, out=self._x0_minus_gt)

    def set_tau(self, tau: float) -> None:
        """New duration in seconds; position, velocity and phase carry on (the velocity does not jump)."""
        self._tau = _positive(tau, "tau")
        self._discretise()

    def set_obstacles(self, pts: ArrayLike) -> None:
        """Point obstacles ``(m, 3)`` in metres; ``m = 0`` clears them."""
        try:
            arr = np.asarray(pts, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"obstacles: expected (m, 3) numbers, got {pts!r}") from None
        if arr.size == 0:
            arr = np.zeros((0, 3))
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise ValueError(f"obstacles: expected shape (m, 3), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError("obstacles: must be finite")
        if arr.shape[0] and self._n != 3:
            raise ValueError(f"obstacles: need a 3-D motion, this one has {self._n} dimensions")
        self._field = ObstacleField(arr, self._gamma, self._beta, self._obstacle_range)
        if arr.shape[0] == 0:
            self._v.pk[:] = 0.0

    # -- the cycle -----------------------------------------------------------------------------------------
    def step(self, tracking_error: float = 0.0, dt: float | None = None) -> None:
        """Advance one cycle of ``dt`` seconds (default: the constructor's). ``tracking_error`` (m) is
        ``|x_cmd - x_dmp|`` and slows the phase (phase stopping). Updates x, xd, xdd in place.
        A ``dt`` different from the last one loads its discretisation (computed and kept the first time)."""
        if dt is not None and dt != self._dt:
            self._dt = _positive(dt, "dt")
            self._discretise()
        if tracking_error:
            try:
                finite = math.isfinite(tracking_error)
            except TypeError:
                finite = False
            if not finite:
                raise ValueError(f"tracking_error: must be a finite number, got {tracking_error!r}")
            factor = 1.0 + self._a_e * tracking_error * tracking_error
            s1 = self._s * math.exp(-self._alpha * self._dt / (self._tau * factor))
        else:
            s1 = self._s * self._decay
        if s1 < PHASE_FLOOR:
            s1 = PHASE_FLOOR
        v = self._v
        np.dot(self._goal_map, v.filter, out=self._filter_out)
        np.copyto(v.filter, self._filter_out)
        self._inputs(v, s1)
        np.dot(self._G, v.buf, out=self._out)
        np.copyto(v.head, self._out)
        self._s = s1
        self._t += self._dt

    def copy_state_from(self, other: Integrator) -> None:
        """Take over the whole state of ``other`` (an integrator of the same motion): position, velocity,
        phase, time, tau, goal filter, start and obstacles; this one's own dt stays. Temporal coupling's
        look-ahead runs such a copy ahead of the running integrator."""
        if other._v.buf.shape != self._v.buf.shape:
            raise ValueError("other: an integrator of a motion with other dimensions or bases")
        np.copyto(self._v.buf, other._v.buf)
        np.copyto(self._g_target, other._g_target)
        np.copyto(self._x0, other._x0)
        np.copyto(self._x0_minus_gt, other._x0_minus_gt)
        self._field = other._field
        self._s, self._t = other._s, other._t
        if self._tau != other._tau:
            self._tau = other._tau
            self._discretise()

    # -- read-outs -----------------------------------------------------------------------------------------
    @property
    def s(self) -> float:
        """Phase in (0, 1]."""
        return self._s

    @property
    def t(self) -> float:
        """Seconds integrated since `start`."""
        return self._t

    @property
    def tau(self) -> float:
        """Current duration in seconds."""
        return self._tau

    @property
    def dt(self) -> float:
        """Current cycle length in seconds."""
        return self._dt

    @property
    def goal(self) -> NDArray[np.float64]:
        """The filtered goal g the DMP is pulled to now (a copy)."""
        return self._g_target + self._v.e

    @property
    def goal_target(self) -> NDArray[np.float64]:
        """The goal last given to `set_goal` or `start` (a copy)."""
        return self._g_target.copy()

    @property
    def goal_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(target, e)``, the goal filter's state as held (no copy, no allocation: read, never write):
        the filtered goal is ``target + e``. For a per-cycle record, where ``goal`` would allocate."""
        return self._g_target, self._v.e

    @property
    def start_position(self) -> NDArray[np.float64]:
        """x0 of the ``(g - x0) s`` term (a copy)."""
        return self._x0.copy()

    @property
    def progress(self) -> float:
        """Phase progress ``-ln(s) / alpha`` clipped to [0, 1]: 1 once the phase reached s(tau)."""
        return min(1.0, -math.log(self._s) / self._alpha)

    @property
    def finished(self) -> bool:
        """Phase done, at the goal target within position_tolerance and slower than velocity_tolerance."""
        if self.progress < 1.0:
            return False
        # (1, n) @ (n,) products: a dot of two 1-D arrays would allocate its result
        np.subtract(self.x, self._g_target, out=self._err)
        np.dot(self._err_row, self._err, out=self._norm2)
        if math.sqrt(self._norm2[0]) > self._pos_tol:
            return False
        np.dot(self._xd_row, self.xd, out=self._norm2)
        return math.sqrt(self._norm2[0]) <= self._vel_tol
