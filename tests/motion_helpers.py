"""A Motion built from its weights with the tests' usual gains, in one call (instead of nine arguments)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from dmpd.dmp import alpha_for_final_phase, make_basis
from dmpd.motion import Motion

ALPHA = alpha_for_final_phase(0.01)
"""The phase decay that ends the phase at s = 0.01."""


def make_motion(
    weights: ArrayLike,
    x0: Sequence[float],
    g: Sequence[float],
    tau: float,
    *,
    name: str = "m",
    K: float = 150.0,
    D: float = 24.5,
    alpha: float = ALPHA,
) -> Motion:
    """A 3-D motion with weights (3, n_bases), gains K and D on every axis and time-spaced bases."""
    w = np.asarray(weights, dtype=float)
    return Motion(name, w, [K] * 3, [D] * 3, alpha, make_basis(w.shape[1], alpha), list(x0), list(g), tau)
