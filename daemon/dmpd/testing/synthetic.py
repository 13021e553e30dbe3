"""Synthetic demonstrations: what a camera would record of a known rest-to-rest movement (tests, benchmarks).

The movements follow :func:`minimum_jerk` in time along one of :data:`SHAPES`."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dmpd.motion import Demonstration


def minimum_jerk(u: ArrayLike) -> NDArray[np.float64]:
    """The minimum-jerk profile 10 u^3 - 15 u^4 + 6 u^5 of u in [0, 1] (clipped): 0 to 1, at rest at both
    ends in velocity and acceleration (Flash and Hogan 1985)."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


def _shape_offsets(shape: str, p: NDArray[np.float64]) -> NDArray[np.float64]:
    """Offsets from the start (m) along a path parameter p in [0, 1]."""
    zero = np.zeros_like(p)
    if shape == "line":
        return np.stack([0.3 * p, 0.1 * p, -0.05 * p], axis=1)
    if shape == "parabola":
        return np.stack([0.3 * p, zero, 0.8 * p * (1.0 - p)], axis=1)
    if shape == "s_curve":
        return np.stack([0.3 * p, 0.08 * np.sin(2.0 * np.pi * p), zero], axis=1)
    if shape == "loop":
        return np.stack(
            [0.3 * p - 0.08 * np.sin(2.0 * np.pi * p), zero, 0.08 * (1 - np.cos(2.0 * np.pi * p))], axis=1
        )
    if shape == "zigzag":
        return np.stack([0.3 * p, zero, 0.05 * np.sin(3.0 * np.pi * p)], axis=1)
    raise ValueError(f"shape: one of line, parabola, s_curve, loop, zigzag; got {shape!r}")


SHAPES = ("line", "parabola", "s_curve", "loop", "zigzag")


def synthetic_demonstration(
    shape: str = "parabola",
    *,
    duration: float = 3.5,
    start: ArrayLike = (0.35, -0.1, 0.25),
    scale: float = 1.0,
    rate_hz: float = 15.0,
    noise: float = 0.001,
    rest: tuple[float, float] = (0.6, 0.6),
    jitter: float = 0.3,
    gaps: int = 2,
    outliers: int = 0,
    seed: int = 0,
) -> tuple[Demonstration, Any]:
    """What a camera at ``rate_hz`` would record of a known rest-to-rest movement (tests, benchmarks, demo).

    The ball rests ``rest`` seconds at each end and follows ``shape`` (scaled by ``scale``) with a
    minimum-jerk timing over ``duration`` s. Frame intervals vary by ``jitter`` (fraction), ``gaps``
    runs of 2-4 frames are missing, ``noise`` is the per-axis standard deviation (m) and ``outliers``
    points are displaced by 5-15 cm. Returns the demonstration and the true path ``truth(t)`` on the
    demonstration's clock.
    """
    rng = np.random.default_rng(seed)
    origin = np.asarray(start, dtype=float)
    total = rest[0] + duration + rest[1]
    steps = rng.uniform(1.0 - jitter, 1.0 + jitter, int(total * rate_hz * 1.6) + 10) / rate_hz
    t = np.cumsum(steps)
    t = t[t <= total]
    for _ in range(gaps):
        at = int(rng.integers(3, t.size - 8))
        t = np.delete(t, np.arange(at, at + int(rng.integers(2, 5))))

    def truth(times: ArrayLike) -> NDArray[np.float64]:
        tt = np.asarray(times, dtype=float)
        p = minimum_jerk((np.atleast_1d(tt) - rest[0]) / duration)
        path = origin + scale * _shape_offsets(shape, p)
        return path.reshape((*tt.shape, 3))

    x = truth(t) + rng.normal(0.0, noise, (t.size, 3))
    for i in rng.choice(np.arange(2, t.size - 2), size=outliers, replace=False):
        direction = rng.normal(size=3)
        x[i] += direction / np.linalg.norm(direction) * rng.uniform(0.05, 0.15)
    return Demonstration(t, x, source=f"synthetic:{shape}"), truth


def distance_to_path(points: ArrayLike, polyline: ArrayLike) -> NDArray[np.float64]:
    """Distance of each of ``points`` (n, d) from the polyline through ``polyline`` (m, d): how far a played
    path is from a reproduction sampled finely (the segments' nearest points, not only the vertices)."""
    pts = np.asarray(points, dtype=float)
    line = np.asarray(polyline, dtype=float)
    a, d = line[:-1], np.diff(line, axis=0)
    length2 = np.maximum((d * d).sum(axis=1), 1e-30)
    out = np.empty(len(pts))
    for k, p in enumerate(pts):
        u = np.clip(((p - a) * d).sum(axis=1) / length2, 0.0, 1.0)
        out[k] = np.sqrt(((a + u[:, None] * d - p) ** 2).sum(axis=1)).min()
    return out
