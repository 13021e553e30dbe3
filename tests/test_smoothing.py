"""Smoothing splines with the GCV penalty searched on one eigendecomposition (dmpd.smoothing): the penalty
matrix is the spline's roughness, and the penalty and the spline are scipy's own choice on noisy paths."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.interpolate._bsplines as scipy_bsplines
from scipy.interpolate import CubicSpline, make_smoothing_spline

import dmpd.smoothing as smoothing
from dmpd.smoothing import gcv_penalties, penalty_matrix, smoothing_splines


def _path(n: int, noise: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.01, 0.03, n))  # irregular, as a camera's timestamps
    y = 0.1 * np.stack([np.sin(2 * t), t * np.cos(3 * t), 0.1 * t**2], axis=1)
    return t, y + rng.normal(0.0, noise, y.shape)


def test_the_penalty_matrix_is_the_natural_splines_roughness() -> None:
    t, y = _path(40, 0.0, 1)
    g = y[:, 1]
    spline = CubicSpline(t, g, bc_type="natural")
    fine = np.linspace(t[0], t[-1], 200_001)
    roughness = np.trapezoid(spline(fine, 2) ** 2, fine)
    assert g @ penalty_matrix(t) @ g == pytest.approx(roughness, rel=1e-6)


def _scipy_penalties(t: np.ndarray, y: np.ndarray, w: np.ndarray | None, monkeypatch) -> list[float]:
    chosen: list[float] = []
    search = scipy_bsplines._compute_optimal_gcv_parameter

    def spy(*args):  # type: ignore[no-untyped-def]
        lam = search(*args)
        chosen.append(float(lam))
        return lam

    monkeypatch.setattr(scipy_bsplines, "_compute_optimal_gcv_parameter", spy)
    for k in range(y.shape[1]):
        make_smoothing_spline(t, y[:, k], w=w)
    monkeypatch.undo()
    return chosen


@pytest.mark.parametrize("weighted", [False, True], ids=["equal weights", "rest samples weighted"])
@pytest.mark.parametrize("n, noise, seed", [(60, 1e-3, 0), (250, 5e-4, 1), (400, 2e-3, 2)])
def test_the_penalty_and_the_spline_are_scipys_on_a_noisy_path(n, noise, seed, weighted, monkeypatch) -> None:
    t, y = _path(n, noise, seed)
    w = np.where(np.arange(n) % 9 == 0, 50.0, 1.0) if weighted else None
    ours = gcv_penalties(t, y, w)
    theirs = _scipy_penalties(t, y, w, monkeypatch)
    np.testing.assert_allclose(ours, theirs, rtol=1e-3)  # the bounded search's own tolerance
    for k, spline in enumerate(smoothing_splines(t, y, w)):
        reference = make_smoothing_spline(t, y[:, k], w=w)
        assert float(np.abs(spline(t) - reference(t)).max()) < 1e-3 * noise


def test_a_long_path_is_searched_by_scipy_itself(monkeypatch) -> None:
    t, y = _path(80, 1e-3, 3)
    monkeypatch.setattr(smoothing, "EIGEN_MAX", 50)
    monkeypatch.setattr(smoothing, "gcv_penalties", lambda *a: pytest.fail("the eigendecomposition was used"))
    for k, spline in enumerate(smoothing_splines(t, y)):
        np.testing.assert_array_equal(spline(t), make_smoothing_spline(t, y[:, k])(t))
