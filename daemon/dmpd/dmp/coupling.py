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

import numpy as np
from numpy.typing import ArrayLike, NDArray


def phase_rate_factor(tracking_error: float, a_e: float) -> float:
    """``1 / (1 + a_e e^2)``: the factor on the phase rate while the follower lags by ``e`` metres."""
    return 1.0 / (1.0 + a_e * tracking_error * tracking_error)


def obstacle_term(
    x: ArrayLike,
    v: ArrayLike,
    obstacles: ArrayLike,
    gamma: float = 1000.0,
    beta: float = 20.0 / np.pi,
    obstacle_range: float | None = None,
) -> NDArray[np.float64]:
    """``p(x, v)`` of eq. 11 summed over point obstacles ``(m, 3)``; v is the tau-scaled velocity."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    obs = np.asarray(obstacles, dtype=float).reshape(-1, 3)
    p = np.zeros(3)
    v_norm = float(np.linalg.norm(v))
    if obs.shape[0] == 0 or v_norm < 1e-12:
        return p
    d = obs - x
    d_norm = np.linalg.norm(d, axis=1)
    r = np.cross(d, v)
    r_norm = np.linalg.norm(r, axis=1)
    ok = (d_norm > 1e-12) & (r_norm > 1e-12 * v_norm * np.maximum(d_norm, 1e-12))
    if not np.any(ok):
        return p
    cos_phi = np.clip((d[ok] @ v) / (d_norm[ok] * v_norm), -1.0, 1.0)
    phi = np.arccos(cos_phi)
    gain = gamma * phi * np.exp(-beta * phi)
    if obstacle_range is not None:
        gain = gain * np.exp(-d_norm[ok] / obstacle_range)
    turned = np.cross(r[ok] / r_norm[ok, None], v)
    return (gain[:, None] * turned).sum(axis=0)
