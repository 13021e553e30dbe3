"""Gaussian basis functions in phase, ``psi_i(s) = exp(-h_i (s - c_i)^2)``.

Two placements (thesis section 5.4 and 7.2.3):

* ``"time"`` (default): centres equally spaced in normalised time ``u = t / tau`` over [0, 1] and mapped to
  phase, ``c_i = exp(-alpha u_i)``. A width ``h_u`` in normalised time becomes, by linearising
  ``s(u)`` at the centre (``ds/du = -alpha c_i``), ``h_i = h_u / (alpha c_i)^2``: every Gaussian then has
  the same width in time, so the whole duration is covered evenly.
* ``"phase"``: centres equally spaced in phase over [s(tau), 1], one width ``h`` in phase units.

``width=None`` chooses the width so that each Gaussian has fallen to half height at its neighbours'
centres (``h = ln 2 / spacing^2`` in the placement's own unit; neighbours then cross at 2^(-1/4) = 0.84).
The thesis' width ``W`` (in s^-2 over a motion of ``T`` seconds, Gaussians in time) corresponds to
``h_u = W T^2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

SPACINGS = ("time", "phase")


def alpha_for_final_phase(s_end: float = 0.01) -> float:
    """The canonical rate with ``s(tau) = s_end``: ``alpha = -ln(s_end)`` (4.605 for 0.01)."""
    if not 0.0 < s_end < 1.0:
        raise ValueError(f"s_end: must lie in (0, 1), got {s_end!r}")
    return -math.log(s_end)


@dataclass(frozen=True, eq=False)
class Basis:
    """Centres ``c`` (phase) and widths ``h`` of the Gaussians, and how they were placed."""

    centres: NDArray[np.float64]
    widths: NDArray[np.float64]
    spacing: str = "time"

    def __post_init__(self) -> None:
        c = np.array(self.centres, dtype=float).reshape(-1)
        h = np.array(self.widths, dtype=float).reshape(-1)
        if c.size == 0:
            raise ValueError("basis.centres: at least one basis function is needed")
        if c.shape != h.shape:
            raise ValueError(f"basis.widths: {h.size} widths for {c.size} centres")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(h))):
            raise ValueError("basis: centres and widths must be finite")
        if np.any(c <= 0.0) or np.any(c > 1.0):
            raise ValueError("basis.centres: phase centres must lie in (0, 1]")
        if np.any(h <= 0.0):
            raise ValueError("basis.widths: widths must be > 0")
        if self.spacing not in SPACINGS:
            raise ValueError(f"basis.spacing: must be one of {SPACINGS}, got {self.spacing!r}")
        c.setflags(write=False)
        h.setflags(write=False)
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "widths", h)

    @property
    def size(self) -> int:
        """Number of basis functions M."""
        return int(self.centres.size)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Basis):
            return NotImplemented
        return (
            self.spacing == other.spacing
            and np.array_equal(self.centres, other.centres)
            and np.array_equal(self.widths, other.widths)
        )

    __hash__ = None  # type: ignore[assignment]


def _check_count(n: int) -> None:
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise ValueError(f"n_bases: must be an integer >= 1, got {n!r}")


def _check_alpha(alpha: float) -> None:
    if (
        isinstance(alpha, bool)
        or not isinstance(alpha, (int, float, np.number))
        or not 0.0 < alpha < math.inf
    ):
        raise ValueError(f"alpha: must be a finite number > 0, got {alpha!r}")


def time_spaced_basis(n: int, alpha: float, width: float | None = None) -> Basis:
    """Centres equally spaced in normalised time, ``c_i = exp(-alpha u_i)``, ``h_i = h_u / (alpha c_i)^2``.

    ``width`` is ``h_u`` in normalised time (u = t / tau); None gives half height at the neighbours' centres.
    """
    _check_count(n)
    _check_alpha(alpha)
    u = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    spacing = 1.0 / (n - 1) if n > 1 else 1.0
    h_u = math.log(2.0) / spacing**2 if width is None else float(width)
    if not (math.isfinite(h_u) and h_u > 0.0):
        raise ValueError(f"width: must be finite and > 0, got {width!r}")
    c = np.exp(-alpha * u)
    return Basis(c, h_u / (alpha * c) ** 2, "time")


def phase_spaced_basis(n: int, alpha: float, width: float | None = None) -> Basis:
    """Centres equally spaced in phase over ``[exp(-alpha), 1]`` with one width ``h`` (phase units)."""
    _check_count(n)
    _check_alpha(alpha)
    s_end = math.exp(-alpha)
    c = np.linspace(1.0, s_end, n) if n > 1 else np.ones(1)
    spacing = (1.0 - s_end) / (n - 1) if n > 1 else 1.0
    h = math.log(2.0) / spacing**2 if width is None else float(width)
    if not (math.isfinite(h) and h > 0.0):
        raise ValueError(f"width: must be finite and > 0, got {width!r}")
    return Basis(c, np.full(n, h), "phase")


def make_basis(n: int, alpha: float, spacing: str = "time", width: float | None = None) -> Basis:
    """`time_spaced_basis` or `phase_spaced_basis` by name."""
    if spacing == "time":
        return time_spaced_basis(n, alpha, width)
    if spacing == "phase":
        return phase_spaced_basis(n, alpha, width)
    raise ValueError(f"spacing: must be one of {SPACINGS}, got {spacing!r}")
