"""Coupling terms: obstacle avoidance (steering angle) and phase stopping.

Obstacle avoidance (Hoffmann 2009; thesis eq. 10-11), for each point obstacle o:

    phi   = arccos((o - x)^T v / (|o - x| |v|))           angle between the heading and the obstacle
    R v   = r_hat x v,   r = (o - x) x v                   v turned by pi/2 about r (away from o)
    p     = gamma * R v * phi * exp(-beta * phi)           summed over obstacles

with v = tau dx/dt. ``gamma`` is dimensionless here (tau^2 ddx = ... + p, everything in metres).
Optional ``obstacle_range`` multiplies each obstacle's term by ``exp(-|o - x| / range)`` so that far
obstacles have no effect; None keeps the thesis' pure angle form.

Phase stopping: ``tau ds/dt = -alpha s / (1 + a_e |e|^2)`` with e the tracking error (metres).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray


def phase_rate_factor(tracking_error: float, a_e: float) -> float:
    """``1 / (1 + a_e e^2)``: the factor on the phase rate while the follower lags by ``e`` metres."""
    return 1.0 / (1.0 + a_e * tracking_error * tracking_error)


class ObstacleField:
    """Point obstacles ``(m, 3)`` and the work arrays to evaluate their term without allocating.

    `term` computes p(x, v) of eq. 11 summed over the obstacles, into ``out``. A near-zero velocity gives
    p = 0; an obstacle exactly on the heading line (r = 0) or at x contributes nothing.
    """

    def __init__(
        self,
        obstacles: ArrayLike,
        gamma: float = 1000.0,
        beta: float = 20.0 / np.pi,
        obstacle_range: float | None = None,
    ) -> None:
        obs = np.array(obstacles, dtype=float).reshape(-1, 3)
        m = obs.shape[0]
        self.obstacles = obs
        self._gamma = np.full((), float(gamma))
        self._minus_beta = np.full((), -float(beta))
        self._minus_inv_range = None if obstacle_range is None else np.full((), -1.0 / float(obstacle_range))
        self._d = np.zeros((m, 3))
        self._x_rows = np.zeros((m, 3))
        self._v_row = np.zeros((1, 3))
        self._v_vec = self._v_row[0]
        self._vv = np.zeros(1)
        self._r = np.zeros((m, 3))
        self._turned = np.zeros((m, 3))
        self._sq = np.zeros((m, 3))
        self._d_norm = np.zeros(m)
        self._r_norm = np.zeros(m)
        self._ones = np.ones(3)
        self._one = np.ones(())
        self._minus_one = np.full((), -1.0)
        self._cos = np.zeros(m)
        self._gain = np.zeros(m)
        self._tmp = np.zeros(m)
        self._skew = np.zeros((3, 3))
        self._scale = np.zeros(())
        self._tiny = np.full((), 1e-12)

    @property
    def count(self) -> int:
        """Number of obstacles m."""
        return int(self.obstacles.shape[0])

    def term(self, x: NDArray[np.float64], v: NDArray[np.float64], out: NDArray[np.float64]) -> None:
        """``out = p(x, v)``; x in metres, v the tau-scaled velocity; allocates no array."""
        np.copyto(self._v_vec, v)
        np.dot(self._v_row, self._v_vec, out=self._vv)  # (1, 3) @ (3,): a 1-D dot would allocate
        v_norm = math.sqrt(self._vv[0])
        if self.count == 0 or v_norm < 1e-12:
            out[:] = 0.0
            return
        d, r, sk = self._d, self._r, self._skew
        np.copyto(self._x_rows, x)  # a broadcasting subtract would allocate its iterator; copyto does not
        np.subtract(self.obstacles, self._x_rows, out=d)
        np.multiply(d, d, out=self._sq)
        np.dot(self._sq, self._ones, out=self._d_norm)  # row sums (a reduction with axis= would allocate)
        np.sqrt(self._d_norm, out=self._d_norm)
        np.maximum(self._d_norm, self._tiny, out=self._d_norm)
        # rows d @ S with S = [v]x^T give v x d = -(d x v); the second product r @ S then gives
        # v x (-r_hat) = r_hat x v, the direction of eq. 11 (the two signs cancel)
        sk[0, 1], sk[0, 2], sk[1, 2] = v[2], -v[1], v[0]
        sk[1, 0], sk[2, 0], sk[2, 1] = -v[2], v[1], -v[0]
        np.dot(d, sk, out=r)
        np.multiply(r, r, out=self._sq)
        np.dot(self._sq, self._ones, out=self._r_norm)
        np.sqrt(self._r_norm, out=self._r_norm)
        np.maximum(self._r_norm, self._tiny, out=self._r_norm)
        # r x v (v turned by pi/2 about r, away from the obstacle); the 1 / |r| goes into the gain
        np.dot(r, sk, out=self._turned)
        # phi = arccos(d . v / (|d| |v|)), gain = gamma phi exp(-beta phi) [exp(-|d| / range)]
        np.dot(d, v, out=self._cos)
        np.divide(self._cos, self._d_norm, out=self._cos)
        self._scale.fill(1.0 / v_norm)
        np.multiply(self._cos, self._scale, out=self._cos)
        np.minimum(self._cos, self._one, out=self._cos)
        np.maximum(self._cos, self._minus_one, out=self._cos)
        phi = np.arccos(self._cos, out=self._cos)
        np.multiply(phi, self._minus_beta, out=self._gain)
        np.exp(self._gain, out=self._gain)
        np.multiply(self._gain, phi, out=self._gain)
        np.multiply(self._gain, self._gamma, out=self._gain)
        np.divide(self._gain, self._r_norm, out=self._gain)
        if self._minus_inv_range is not None:
            np.multiply(self._d_norm, self._minus_inv_range, out=self._tmp)
            np.exp(self._tmp, out=self._tmp)
            np.multiply(self._gain, self._tmp, out=self._gain)
        np.dot(self._gain, self._turned, out=out)


def obstacle_term(
    x: ArrayLike,
    v: ArrayLike,
    obstacles: ArrayLike,
    gamma: float = 1000.0,
    beta: float = 20.0 / np.pi,
    obstacle_range: float | None = None,
) -> NDArray[np.float64]:
    """``p(x, v)`` of eq. 11 summed over point obstacles ``(m, 3)``; v is the tau-scaled velocity."""
    out = np.zeros(3)
    field = ObstacleField(obstacles, gamma, beta, obstacle_range)
    field.term(np.asarray(x, dtype=float), np.asarray(v, dtype=float), out)
    return out
