"""Cubic smoothing splines, the penalty chosen by generalised cross-validation, all axes of a path at once.

Notation. Samples ``(t_i, y_i)``, i = 1..n, with weights ``w_i > 0`` (W = diag w). The smoothing spline of
penalty lam minimises ``sum_i w_i (y_i - f(t_i))^2 + lam * integral f''(t)^2 dt``; it is the natural cubic
spline with knots at the t_i whose values g = f(t) solve ``(W + lam K) g = W y``, with ``K = Q R^-1 Q^T``
(Green and Silverman, "Nonparametric Regression and Generalized Linear Models", 1994, section 2.1): for
``h_j = t_{j+1} - t_j`` and each inner knot j,

    Q[j-1, j] = 1 / h_{j-1},   Q[j, j] = -1 / h_{j-1} - 1 / h_j,   Q[j+1, j] = 1 / h_j,
    R[j, j] = (h_{j-1} + h_j) / 3,   R[j, j+1] = R[j+1, j] = h_j / 6.

The influence matrix is ``A(lam) = (W + lam K)^-1 W`` and generalised cross-validation (Craven and Wahba,
Numer. Math. 31, 1979) takes the lam in (0, n) that minimises

    GCV(lam) = (1/n) ||y - A y||^2 / (1 - tr(A) / n)^2

(the unweighted residual, as scipy's ``make_smoothing_spline`` defines it; its ``lam`` is the same
penalty). scipy evaluates it by a banded recurrence written element by element in Python (Hutchinson and
de Hoog, Numer. Math. 47, 1985), some 60 ms per evaluation at n = 400 and some 40 evaluations per axis:
2.5 s of a teach of a 400-sample demonstration. Here, once per path (the axes share t and w), the
eigendecomposition ``W^-1/2 K W^-1/2 = U diag(mu) U^T`` (Demmler and Reinsch, Numer. Math. 24, 1975) makes
every evaluation a few vector operations:

    tr(A) = sum_k 1 / (1 + lam mu_k),    y - A y = W^-1/2 U (phi * b),   phi = lam mu / (1 + lam mu),
    b = U^T W^1/2 y

and the minimisation is scipy's own (bounded Brent on (0, n)); the spline of the chosen lam is then
``make_smoothing_spline(t, y, w, lam)``, a single banded solve. The decomposition costs O(n^3): above
``EIGEN_MAX`` samples scipy's own search is used.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import make_smoothing_spline
from scipy.linalg import eigh, solve_banded
from scipy.optimize import minimize_scalar

EIGEN_MAX = 2000
"""Samples up to which the penalty is searched on the eigendecomposition (about 1 s at 2000 here)."""


def penalty_matrix(t: NDArray[np.float64]) -> NDArray[np.float64]:
    """K = Q R^-1 Q^T of the module docstring, (n, n): ``g^T K g`` is the integral of the natural cubic
    spline's f''^2 through the values g at the knots t (strictly increasing, n >= 3)."""
    n = t.shape[0]
    h = np.diff(t)
    q = np.zeros((n, n - 2))
    inner = np.arange(n - 2)
    q[inner, inner] = 1.0 / h[:-1]
    q[inner + 1, inner] = -1.0 / h[:-1] - 1.0 / h[1:]
    q[inner + 2, inner] = 1.0 / h[1:]
    bands = np.zeros((3, n - 2))  # R in LAPACK banded storage (upper, diagonal, lower)
    bands[0, 1:] = h[1:-1] / 6.0
    bands[1] = (h[:-1] + h[1:]) / 3.0
    bands[2, :-1] = h[1:-1] / 6.0
    return q @ solve_banded((1, 1), bands, q.T)


def gcv_penalties(
    t: NDArray[np.float64], y: NDArray[np.float64], w: NDArray[np.float64] | None = None
) -> list[float]:
    """The GCV penalty lam of each column of ``y`` (n, d) sampled at ``t`` with weights ``w`` (module
    docstring): what ``make_smoothing_spline(t, y[:, k], w)`` chooses, found on one eigendecomposition."""
    n = t.shape[0]
    w = np.ones(n) if w is None else np.asarray(w, dtype=float)
    root = np.sqrt(w)
    c = penalty_matrix(t) / root[:, None] / root[None, :]
    mu, u = eigh(c)
    np.maximum(mu, 0.0, out=mu)  # K is positive semi-definite; the two null directions round to +-1e-12
    v = u / root[:, None]  # W^-1/2 U
    gram = None if np.all(w == w[0]) else v.T @ v  # equal weights: V^T V = I / w
    out = []
    for k in range(y.shape[1]):
        b = u.T @ (root * y[:, k])

        def gcv(lam: float, b: NDArray[np.float64] = b) -> float:
            phi = lam * mu / (1.0 + lam * mu)
            z = phi * b
            residual = float(z @ z) / w[0] if gram is None else float(z @ gram @ z)
            trace = float(np.sum(1.0 / (1.0 + lam * mu)))
            return residual / n / (1.0 - trace / n) ** 2

        found = minimize_scalar(gcv, bounds=(0, n), method="Bounded")
        if not found.success:
            raise ValueError(f"the smoothing penalty was not found: {found.message}")
        out.append(float(found.x))
    return out


def smoothing_splines(
    t: NDArray[np.float64], y: NDArray[np.float64], w: NDArray[np.float64] | None = None
) -> list[Any]:
    """One cubic smoothing spline per column of ``y`` (n, d) at ``t``, each with its GCV penalty: scipy's
    ``make_smoothing_spline(t, y[:, k], w)``, the penalty found as the module docstring says."""
    if t.shape[0] > EIGEN_MAX or t.shape[0] < 5:
        return [make_smoothing_spline(t, y[:, k], w=w) for k in range(y.shape[1])]
    lams = gcv_penalties(t, y, w)
    return [make_smoothing_spline(t, y[:, k], w=w, lam=lam) for k, lam in enumerate(lams)]
