"""Learning the weights: the forcing target and a ridge least-squares fit.

With v = tau dx/dt the transformation system (eq. 8) solved for f gives the target

    f_target(t) = (tau^2 ddx + D tau dx) / K - (g - x) + (g - x0) s(t)

(thesis eq. 13 and 28 are garbled; this is eq. 8 rearranged). Minimising
``sum_t (f_target(t) - f(s(t)))^2 + lambda * sum_i G_ii w_i^2`` with ``G = A^T A`` and ``A`` the regressors
``s psi_i / sum psi`` is a ridge regression whose penalty is scaled by each column's own energy, so that
the late time-spaced bases (columns multiplied by small s) are not shrunk more than the early ones.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dmpd.dmp.basis import Basis
from dmpd.dmp.forcing import normalised_activations


def design_matrix(s: ArrayLike, basis: Basis) -> NDArray[np.float64]:
    """Regressor matrix ``A_jk = s_j psi_k(s_j) / sum_i psi_i(s_j)`` of shape ``(N, M)``."""
    return normalised_activations(np.asarray(s, dtype=float).reshape(-1), basis)


def forcing_target(
    x: ArrayLike,
    xd: ArrayLike,
    xdd: ArrayLike,
    s: ArrayLike,
    tau: float,
    K: ArrayLike,
    D: ArrayLike,
    x0: ArrayLike,
    g: ArrayLike,
) -> NDArray[np.float64]:
    """``f_target = (tau^2 xdd + D tau xd) / K - (g - x) + (g - x0) s`` for samples ``(N, n_dims)``."""
    x, xd, xdd = (np.asarray(a, dtype=float) for a in (x, xd, xdd))
    s = np.asarray(s, dtype=float).reshape(-1, 1)
    K, D, x0, g = (np.asarray(a, dtype=float) for a in (K, D, x0, g))
    return (tau**2 * xdd + D * tau * xd) / K - (g - x) + (g - x0) * s


def fit_weights(design: ArrayLike, f_target: ArrayLike, ridge: float = 1e-8) -> NDArray[np.float64]:
    """Ridge solution ``w = (G + ridge diag(G))^-1 A^T F``, shape ``(n_dims, M)``.

    ``design`` is ``(N, M)`` (rows of several demonstrations may be stacked), ``f_target`` ``(N, n_dims)``.
    """
    A = np.asarray(design, dtype=float)
    F = np.asarray(f_target, dtype=float)
    if F.ndim == 1:
        F = F[:, None]
    if A.ndim != 2 or F.shape[0] != A.shape[0]:
        raise ValueError(f"design/f_target: {A.shape} regressors for {F.shape} targets")
    if not ridge >= 0.0:  # also refuses NaN
        raise ValueError(f"ridge: must be >= 0, got {ridge!r}")
    G = A.T @ A
    diag = np.diag(G).copy()
    # a column no sample excites gets a unit penalty, i.e. weight 0, instead of a singular system
    diag[diag <= 1e-300] = 1.0 / max(ridge, 1e-12)
    G[np.diag_indices_from(G)] += ridge * diag + 1e-300
    return np.linalg.solve(G, A.T @ F).T
