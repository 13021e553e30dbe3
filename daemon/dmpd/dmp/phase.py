"""The canonical system without coupling: ``tau ds/dt = -alpha s``, ``s(0) = 1``.

Closed form ``s(t) = exp(-alpha t / tau)`` and its inverse ``t(s) = -tau ln(s) / alpha`` (thesis eq. 24).
The integrator keeps the phase as a state (phase stopping changes its rate); these closed forms serve
learning, where the demonstration's own clock defines the phase.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def phase(t: ArrayLike, tau: float, alpha: float) -> NDArray[np.float64]:
    """``s(t) = exp(-alpha t / tau)`` for times ``t`` in seconds."""
    return np.exp(-alpha * np.asarray(t, dtype=float) / tau)


def phase_time(s: ArrayLike, tau: float, alpha: float) -> NDArray[np.float64]:
    """Inverse of `phase`: ``t(s) = -tau ln(s) / alpha`` (thesis eq. 24)."""
    return -tau * np.log(np.asarray(s, dtype=float)) / alpha
