"""The forcing term ``f(s) = s * sum_i w_i psi_i(s) / sum_i psi_i(s)`` (thesis eq. 3 and 25).

Below the last centre (``s < min c_i``, i.e. after t = tau) the activations are evaluated at
``min c_i``: the normalised mixture stays that of the last Gaussian and the factor s alone takes f to zero.
This keeps every activation away from underflow for any width and makes the tail after tau plain decay.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dmpd.dmp.basis import Basis

# Activations are floored at exp(-200): far tails would otherwise be subnormal numbers, which make the
# least-squares products several times slower; the floor changes f by less than 1e-80 relative.
EXPONENT_CUT = -200.0


def activations(s: ArrayLike, basis: Basis) -> NDArray[np.float64]:
    """``psi_i(s)`` for phases ``s`` (any shape); result has shape ``s.shape + (M,)``."""
    s_eval = np.maximum(np.asarray(s, dtype=float), basis.centres.min())
    exponent = s_eval[..., None] - basis.centres
    np.square(exponent, out=exponent)
    exponent *= -basis.widths
    np.maximum(exponent, EXPONENT_CUT, out=exponent)
    return np.exp(exponent, out=exponent)


def normalised_activations(s: ArrayLike, basis: Basis) -> NDArray[np.float64]:
    """``s psi_i(s) / sum_j psi_j(s)``: the regressors of f (thesis eq. 30)."""
    s_arr = np.asarray(s, dtype=float)
    psi = activations(s_arr, basis)
    psi *= s_arr[..., None] / psi.sum(axis=-1, keepdims=True)
    return psi


def forcing(s: ArrayLike, weights: ArrayLike, basis: Basis) -> NDArray[np.float64]:
    """``f(s)`` for weights ``(n_dims, M)``; result has shape ``s.shape + (n_dims,)``."""
    return normalised_activations(s, basis) @ np.asarray(weights, dtype=float).T
