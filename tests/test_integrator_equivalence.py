"""The packed integrator step (one product G V per cycle, psi' and s (x0 - g) scaled by one product) gives the
states of the step written out per dimension: the phase's exact decay and the critically damped goal filter's
exact solution (e and its rate), the forcing term from
``normalised_activations``, and the exact first-order-hold map of ``discretise``; to 1e-12 over a play with a
goal change, a tau change, phase stopping and a missed cycle."""

from __future__ import annotations

import math

import numpy as np
from motion_helpers import make_motion

from dmpd.dmp import Integrator, alpha_for_final_phase
from dmpd.dmp.forcing import normalised_activations
from dmpd.dmp.integrator import discretise


class _Reference:
    """The integrator's maths one dimension at a time (module docstring of dmpd.dmp.integrator)."""

    def __init__(self, motion, goal_rate: float, a_e: float) -> None:
        self.m, self.goal_rate, self.a_e = motion, goal_rate, a_e
        self.K, self.D = np.asarray(motion.K, float), np.asarray(motion.D, float)
        self.w = np.asarray(motion.weights, float)
        self.x0 = np.asarray(motion.x0, float)
        self.gt = np.asarray(motion.g, float)
        self.e, self.e_rate = np.zeros(3), np.zeros(3)
        self.x, self.xd = self.x0.copy(), np.zeros(3)
        self.s, self.tau = 1.0, float(motion.tau)
        self.u = self._u(1.0)

    def _u(self, s: float) -> np.ndarray:
        g = self.gt + self.e
        f = normalised_activations(s, self.m.basis) @ self.w.T
        return self.K * (g - (g - self.x0) * s + f)

    def set_goal(self, g) -> None:
        new = np.asarray(g, float)
        self.e = self.gt + self.e - new
        self.gt = new

    def step(self, err: float, h: float) -> None:
        self.s = max(self.s * math.exp(-self.m.alpha * h / (self.tau * (1.0 + self.a_e * err * err))), 1e-300)
        w = self.goal_rate / self.tau  # e(t) = (e0 + (e0' + w e0) t) exp(-w t)
        c = self.e_rate + w * self.e
        self.e, self.e_rate = (
            (self.e + c * h) * math.exp(-w * h),
            (c - w * (self.e + c * h)) * math.exp(-w * h),
        )
        u1 = self._u(self.s)
        xdd = np.zeros(3)
        for d in range(3):
            md = discretise(self.K[d], self.D[d], self.tau, h)
            self.x[d], self.xd[d], xdd[d] = md @ [self.x[d], self.xd[d], self.u[d], u1[d]]
        self.u = u1
        self.xdd = xdd


def test_the_packed_step_gives_the_per_dimension_states() -> None:
    rng = np.random.default_rng(7)
    alpha = alpha_for_final_phase(0.01)
    motion = make_motion(rng.normal(0, 2.0, (3, 15)), [0.33, -0.1, 0.32], [0.4, 0.1, 0.4], 2.0, alpha=alpha)
    dt = 0.0071
    integ = Integrator(motion, dt, goal_rate=6.0, a_e=1e4)
    ref = _Reference(motion, 6.0, 1e4)
    worst = 0.0
    for k in range(600):
        if k == 100:
            integ.set_goal([0.35, 0.05, 0.45])
            ref.set_goal([0.35, 0.05, 0.45])
        if k == 250:
            integ.set_tau(3.0)
            ref.tau = 3.0
        err = 0.004 if 300 <= k < 340 else 0.0
        h = 2 * dt if k == 400 else dt  # a missed cycle: two cycles' time in one step
        integ.step(err, h)
        ref.step(err, h)
        for got, want in ((integ.x, ref.x), (integ.xd, ref.xd), (integ.xdd, ref.xdd)):
            worst = max(worst, float(np.abs(got - want).max()))
        assert integ.s == ref.s or abs(integ.s - ref.s) <= 1e-15
    assert worst <= 1e-12, worst
    assert float(np.abs(integ.goal - (ref.gt + ref.e)).max()) <= 1e-15


def test_a_copy_steps_on_exactly_as_its_original() -> None:
    rng = np.random.default_rng(8)
    motion = make_motion(rng.normal(0, 2.0, (3, 15)), [0.3, 0.0, 0.3], [0.42, 0.12, 0.38], 1.5)
    a, b = Integrator(motion, 0.005), Integrator(motion, 0.005)
    for _ in range(50):
        a.step(0.001)
    a.set_goal([0.4, 0.1, 0.4])
    b.copy_state_from(a)
    for _ in range(200):
        a.step(0.0)
        b.step(0.0)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.xd, b.xd) and np.array_equal(a.xdd, b.xdd)
    assert a.s == b.s and a.t == b.t
