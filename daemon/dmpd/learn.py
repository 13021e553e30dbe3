"""From demonstrations (timestamps and points) to a `Motion`, and back (reproduction, recognition).

Pipeline of `clean` (each step on the real, irregular timestamps; a 15 Hz camera with gaps):

1. outliers: a point far from the running median of its neighbours (window 5) is dropped, then a point far
   from a first smoothing spline; "far" is ``max(outlier_sigmas * 1.4826 * MAD, outlier_floor)``;
2. smoothing: one cubic smoothing spline per axis (scipy ``make_smoothing_spline``, penalty by generalised
   cross-validation, searched on one eigendecomposition for all axes: `dmpd.smoothing`), so velocity and
   acceleration are the spline's derivatives, not differences of noise;
3. rest at both ends: the movement lies between the first instant the smoothed path leaves a ball around
   its start and the last instant it is outside a ball around its end (radius ``rest_noise_factor`` times
   the noise, estimated from the spline's residuals, or ``rest_travel_fraction`` of the travel, >= 1 mm).
   Walking outwards from those instants, the samples beyond the speed's fall below ``rest_speed_fraction``
   of its peak are the ball at rest: they are replaced by their mean (one position, held still) and the
   spline is fitted again with those samples weighted `REST_WEIGHT`, so that the movement starts and ends
   at rest instead of with the velocity of the noise (unless that fit strays from the unweighted one by
   more than the noise: the weights also sway the cross-validated smoothing of a fast, sparse movement).
   The cut is where the new spline's speed, walking outwards, falls below ``cut_speed_fraction`` of its
   peak (at most a quarter of the movement beyond the rest boundary);
4. the cleaned movement is sampled on a uniform grid from t = 0 (duration = tau of the motion).

`learn` then builds the target of docs/design.md ("Learning"),
``f_target = (tau^2 ddx + D tau dx)/K - (g - x) + (g - x0) s``, stacks the rows of all demonstrations
(each with its own tau, x0 and g) and solves the ridge problem of
`dmpd.dmp.fit_weights`. The fit report replays the motion with the online integrator at the control cycle
and compares with each cleaned demonstration.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import median_filter

from dmpd.dmp import Integrator, alpha_for_final_phase, design_matrix, fit_weights, forcing_target, make_basis
from dmpd.dmp.integrator import DEFAULT_DT
from dmpd.motion import MIN_SAMPLES, Demonstration, Motion  # the record lives in motion (no scipy)
from dmpd.smoothing import smoothing_splines

REST_WEIGHT = 100.0  # spline weight of the rest samples (their mean): pins the spline still there
DEFAULT_K = 150.0
AUTO_BASIS_COUNTS = (4, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 60, 80, 100)


@dataclass(frozen=True, eq=False)
class CleanDemo:
    """A cleaned movement on a uniform grid from t = 0: positions, velocities, accelerations."""

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    xd: NDArray[np.float64]
    xdd: NDArray[np.float64]
    t_start: float  # where the movement starts on the demonstration's clock
    kept: NDArray[np.bool_]  # raw samples that survived outlier rejection
    splines: list[Any]  # the smoothing splines, one per axis, on the demonstration's clock

    @property
    def duration(self) -> float:
        """Duration of the movement in seconds (the motion's tau)."""
        return float(self.t[-1])


@dataclass(frozen=True)
class Rollout:
    """An offline reproduction: times (N,), phase (N,), positions, velocities, accelerations (N, d)."""

    t: NDArray[np.float64]
    s: NDArray[np.float64]
    x: NDArray[np.float64]
    xd: NDArray[np.float64]
    xdd: NDArray[np.float64]


@dataclass(frozen=True)
class Match:
    """One entry of `recognize`'s ranking: shape distance (0 = identical shape; RMS of unit-RMS shapes)."""

    name: str
    distance: float


def _splines(
    t: NDArray[np.float64], x: NDArray[np.float64], weights: NDArray[np.float64] | None = None
) -> list[Any]:
    return smoothing_splines(t, x, weights)


def evaluate_splines(splines: list[Any], t: NDArray[np.float64], nu: int = 0) -> NDArray[np.float64]:
    """The per-axis splines of a cleaning (``CleanDemo.splines``) at times ``t``: (N, d), or a derivative."""
    return np.stack([sp(t, nu) for sp in splines], axis=1)


def _far(residual: NDArray[np.float64], sigmas: float, floor: float) -> NDArray[np.bool_]:
    mad = float(np.median(residual))
    return residual > max(sigmas * 1.4826 * mad, floor)


def _walk_to_rest(speed: NDArray[np.float64], i: int, direction: int, threshold: float, limit: int) -> int:
    """Walk from index i in ``direction`` while the speed is above ``threshold``, at most ``limit`` steps."""
    stop = i + direction * limit
    while 0 <= i + direction < speed.size and speed[i] > threshold and i != stop:
        i += direction
    return i


def clean(
    demo: Demonstration,
    *,
    outlier_sigmas: float = 6.0,
    outlier_floor: float = 0.003,
    rest_noise_factor: float = 4.0,
    rest_travel_fraction: float = 0.01,
    rest_speed_fraction: float = 0.05,
    cut_speed_fraction: float = 0.002,
    min_travel: float = 0.005,
    grid_step: float = 0.005,
) -> CleanDemo:
    """Reject outliers, smooth, trim the rest at both ends; see the module docstring.

    Raises ValueError when an option is not a finite number > 0, too few samples survive or the
    demonstration does not move ``min_travel`` m.
    """
    options = {
        "outlier_sigmas": outlier_sigmas,
        "outlier_floor": outlier_floor,
        "rest_noise_factor": rest_noise_factor,
        "rest_travel_fraction": rest_travel_fraction,
        "rest_speed_fraction": rest_speed_fraction,
        "cut_speed_fraction": cut_speed_fraction,
        "min_travel": min_travel,
        "grid_step": grid_step,
    }
    for option, value in options.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or not (0.0 < value < math.inf):
            raise ValueError(f"{option}: must be a finite number > 0, got {value!r}")
    t, x = demo.t, demo.x
    kept = ~_far(
        np.linalg.norm(x - median_filter(x, size=(5, 1), mode="nearest"), axis=1),
        outlier_sigmas,
        outlier_floor,
    )
    if kept.sum() < MIN_SAMPLES:
        raise ValueError(
            f"demonstration: {int(kept.sum())} samples left after outlier rejection, "
            f"at least {MIN_SAMPLES} are needed"
        )
    splines = _splines(t[kept], x[kept])
    residual = np.linalg.norm(x - evaluate_splines(splines, t), axis=1)
    second = kept & ~_far(residual, outlier_sigmas, outlier_floor)
    if second.sum() >= MIN_SAMPLES and second.sum() < kept.sum():
        kept = second
        splines = _splines(t[kept], x[kept])

    t_first, t_last = float(t[kept][0]), float(t[kept][-1])
    dense = np.linspace(t_first, t_last, max(math.ceil((t_last - t_first) / grid_step) + 1, 50))
    pos = evaluate_splines(splines, dense)
    travel = float(np.max(np.linalg.norm(pos - pos[0], axis=1)))
    if travel < min_travel:
        raise ValueError(
            f"demonstration does not move: it travels {travel * 1000:.2f} mm, at least "
            f"{min_travel * 1000:.1f} mm are needed"
        )
    noise = 1.4826 * float(np.median(np.linalg.norm(x[kept] - evaluate_splines(splines, t[kept]), axis=1)))
    radius = max(rest_noise_factor * noise, rest_travel_fraction * travel, 1e-3)
    left_start = np.flatnonzero(np.linalg.norm(pos - pos[0], axis=1) > radius)
    left_end = np.flatnonzero(np.linalg.norm(pos - pos[-1], axis=1) > radius)
    if left_start.size == 0 or left_end.size == 0 or left_start[0] >= left_end[-1]:
        raise ValueError(
            f"demonstration does not move clearly: its travel ({travel * 1000:.1f} mm) is within the noise "
            f"band of {radius * 1000:.1f} mm"
        )
    i0, i1 = int(left_start[0]), int(left_end[-1])
    speed = np.linalg.norm(evaluate_splines(splines, dense, 1), axis=1)
    slow = rest_speed_fraction * float(speed.max())
    # noise may keep the speed of a long rest above the threshold: walk at most a quarter of the movement
    limit = max((i1 - i0) // 4, 1)
    j0, j1 = _walk_to_rest(speed, i0, -1, slow, limit), _walk_to_rest(speed, i1, 1, slow, limit)
    # the ball rests before j0 and after j1: one position each, held still
    t_kept, x_kept = t[kept], x[kept].copy()
    weights = np.ones(t_kept.size)
    for mask in (t_kept <= dense[j0], t_kept >= dense[j1]):
        if mask.sum() >= 3:
            x_kept[mask] = x_kept[mask].mean(axis=0)
            weights[mask] = REST_WEIGHT
    splines = _splines(t_kept, x_kept)
    if np.any(weights > 1.0):
        # the weights pin the rest still, but they also sway the cross-validated smoothing; keep the pinned
        # fit only where it stays within the noise of the unweighted one over the movement
        pinned = _splines(t_kept, x_kept, weights)
        span = dense[j0 : j1 + 1]
        sway = float(
            np.max(np.linalg.norm(evaluate_splines(pinned, span) - evaluate_splines(splines, span), axis=1))
        )
        if sway <= max(3.0 * noise, 1e-3):
            splines = pinned
    speed = np.linalg.norm(evaluate_splines(splines, dense, 1), axis=1)
    still = cut_speed_fraction * float(speed.max())
    i0, i1 = _walk_to_rest(speed, j0, -1, still, limit), _walk_to_rest(speed, j1, 1, still, limit)
    return _sampled(splines, float(dense[i0]), float(dense[i1]), grid_step, kept)


def _sampled(
    splines: list[Any], t0: float, t1: float, grid_step: float, kept: NDArray[np.bool_]
) -> CleanDemo:
    grid = np.linspace(t0, t1, max(math.ceil((t1 - t0) / grid_step) + 1, 50))
    return CleanDemo(
        t=grid - t0,
        x=evaluate_splines(splines, grid),
        xd=evaluate_splines(splines, grid, 1),
        xdd=evaluate_splines(splines, grid, 2),
        t_start=t0,
        kept=kept,
        splines=splines,
    )


def _per_dim(value: float | ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number or {n} numbers, got {value!r}") from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected a number or shape ({n},), got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite")
    return arr


def reproduce(
    motion: Motion,
    *,
    x0: ArrayLike | None = None,
    goal: ArrayLike | None = None,
    tau: float | None = None,
    v0: ArrayLike | None = None,
    dt: float = DEFAULT_DT,
    duration: float | None = None,
    **integrator_options: Any,
) -> Rollout:
    """Offline rollout with the online `Integrator` (same numbers as the robot would get).

    ``duration`` defaults to tau; the result holds ``round(duration / dt) + 1`` samples from t = 0.
    """
    integ = Integrator(motion, dt=dt, **integrator_options)
    integ.start(x0=x0, v0=v0, goal=goal, tau=tau)
    total = integ.tau if duration is None else float(duration)
    if not (math.isfinite(total) and total > 0.0):
        raise ValueError(f"duration: must be finite and > 0, got {duration!r}")
    steps = round(total / dt)
    n = motion.n_dims
    xs, xds, xdds = np.empty((steps + 1, n)), np.empty((steps + 1, n)), np.empty((steps + 1, n))
    ss, ts = np.empty(steps + 1), np.empty(steps + 1)
    for k in range(steps + 1):
        if k:
            integ.step()
        xs[k], xds[k], xdds[k] = integ.x, integ.xd, integ.xdd
        ss[k], ts[k] = integ.s, integ.t
    return Rollout(ts, ss, xs, xds, xdds)


def _fit_errors(motion: Motion, cleaned: Sequence[CleanDemo], dt: float) -> tuple[float, float, list[float]]:
    """RMSE and max Euclidean error of the reproduction against each cleaned demo (all samples pooled), and
    the RMSE against each demo alone."""
    sq: list[NDArray[np.float64]] = []
    for c in cleaned:
        roll = reproduce(motion, x0=c.x[0], goal=c.x[-1], tau=c.duration, dt=dt, duration=c.duration)
        rep = np.stack([np.interp(c.t, roll.t, roll.x[:, d]) for d in range(motion.n_dims)], axis=1)
        sq.append(np.sum((rep - c.x) ** 2, axis=1))
    pooled = np.concatenate(sq)
    each = [float(np.sqrt(e.mean())) for e in sq]
    return float(np.sqrt(pooled.mean())), float(np.sqrt(pooled.max())), each


def _spread(cleaned: Sequence[CleanDemo], samples: int = 200) -> float:
    """RMS distance of each movement from the movements' mean at the same normalised time (0 for one)."""
    if len(cleaned) < 2:
        return 0.0
    u = np.linspace(0.0, 1.0, samples)
    paths = np.stack(
        [
            np.column_stack([np.interp(u * c.duration, c.t, c.x[:, k]) for k in range(c.x.shape[1])])
            for c in cleaned
        ]
    )
    return float(np.sqrt(np.mean(np.sum((paths - paths.mean(axis=0)) ** 2, axis=2))))


def learn(
    demos: Demonstration | Sequence[Demonstration],
    name: str,
    *,
    n_bases: int | None = None,
    tolerance: float = 2e-4,
    K: float | ArrayLike = DEFAULT_K,
    D: float | ArrayLike | None = None,
    s_end: float = 0.01,
    spacing: str = "time",
    width: float | None = None,
    ridge: float = 1e-8,
    dt: float = DEFAULT_DT,
    source: str = "",
    cleaned: Sequence[CleanDemo] | None = None,
    **clean_options: Any,
) -> Motion:
    """Learn one motion from one or several demonstrations of it.

    ``cleaned``: the demonstrations' movements already cleaned (and aligned: ``dmpd.align.
    aligned_movements``), one per demonstration; else each is cleaned here. With several demonstrations
    the tolerance is ``tolerance`` plus their ``spread`` (the RMS distance of each from their mean at the
    same phase): no motion can come closer to all of them than they are to each other. ``fit`` reports
    both.

    ``n_bases=None`` picks the smallest count of `AUTO_BASIS_COUNTS` whose reproduction RMSE is within
    ``tolerance`` metres (else the most accurate). ``K``, ``D`` per dimension or one number (``D``
    defaults to the critical ``2 sqrt(K)``); ``alpha`` follows from ``s(tau) = s_end``. The motion's x0, g
    and tau are those of the first demonstration; ``fit`` reports rmse and max_error (m, reproduction
    at ``dt`` against the cleaned demos; ``rmse_per_demo`` each alone), n_bases, n_demos, n_samples,
    outliers, duration and whether the tolerance was met.
    """
    demo_list = [demos] if isinstance(demos, Demonstration) else list(demos)
    if not demo_list:
        raise ValueError("demos: at least one demonstration is needed")
    for i, d in enumerate(demo_list):
        if not isinstance(d, Demonstration):
            raise ValueError(f"demos[{i}]: expected a Demonstration, got {type(d).__name__}")
    n = demo_list[0].n_dims
    if any(d.n_dims != n for d in demo_list):
        raise ValueError("demos: all demonstrations must have the same number of dimensions")
    if not (math.isfinite(tolerance) and tolerance > 0.0):
        raise ValueError(f"tolerance: must be finite and > 0, got {tolerance!r}")
    K_arr = _per_dim(K, n, "K")
    if np.any(K_arr <= 0.0):
        raise ValueError("K: spring constants must be > 0")
    D_arr = 2.0 * np.sqrt(K_arr) if D is None else _per_dim(D, n, "D")
    if np.any(D_arr < 0.0):
        raise ValueError("D: damping must be >= 0")
    alpha = alpha_for_final_phase(s_end)
    if cleaned is None:
        cleaned = [clean(d, **clean_options) for d in demo_list]
    elif len(cleaned) != len(demo_list):
        raise ValueError(f"cleaned: {len(cleaned)} movements for {len(demo_list)} demonstrations")
    ref = cleaned[0]
    spread = _spread(cleaned)
    tolerance_applied = tolerance + spread

    rows_s: list[NDArray[np.float64]] = []
    rows_f: list[NDArray[np.float64]] = []
    for c in cleaned:
        s = np.exp(-alpha * c.t / c.duration)
        rows_s.append(s)
        rows_f.append(forcing_target(c.x, c.xd, c.xdd, s, c.duration, K_arr, D_arr, c.x[0], c.x[-1]))
    s_all, f_all = np.concatenate(rows_s), np.concatenate(rows_f)
    raw_kept = int(sum(int(c.kept.sum()) for c in cleaned))

    def build(count: int) -> tuple[Motion, float, float, list[float]]:
        basis = make_basis(count, alpha, spacing, width)
        weights = fit_weights(design_matrix(s_all, basis), f_all, ridge)
        motion = Motion(
            name=name,
            weights=weights,
            K=K_arr,
            D=D_arr,
            alpha=alpha,
            basis=basis,
            x0=ref.x[0],
            g=ref.x[-1],
            tau=ref.duration,
            source=source,
        )
        rmse, max_err, each = _fit_errors(motion, cleaned, dt)
        return motion, rmse, max_err, each

    if n_bases is not None:
        motion, rmse, max_err, each = build(n_bases)
    else:
        counts = [c for c in AUTO_BASIS_COUNTS if c <= max(raw_kept, AUTO_BASIS_COUNTS[0])]
        best: tuple[Motion, float, float, list[float]] | None = None
        for count in counts:
            trial = build(count)
            if best is None or trial[1] < best[1]:
                best = trial
            if trial[1] <= tolerance_applied:
                best = trial
                break
        assert best is not None
        motion, rmse, max_err, each = best
    fit = {
        "rmse": rmse,
        "max_error": max_err,
        "rmse_per_demo": each,
        "n_bases": motion.n_bases,
        "n_demos": len(cleaned),
        "n_samples": int(sum(d.t.size for d in demo_list)),
        "outliers": int(sum(d.t.size for d in demo_list)) - raw_kept,
        "duration": ref.duration,
        "tolerance": tolerance_applied,
        "spread": spread,
        "tolerance_met": bool(rmse <= tolerance_applied),
        "ridge": ridge,
        "dt": dt,
    }
    return Motion(
        name=name,
        weights=motion.weights,
        K=K_arr,
        D=D_arr,
        alpha=alpha,
        basis=motion.basis,
        x0=ref.x[0],
        g=ref.x[-1],
        tau=ref.duration,
        fit=fit,
        source=source,
    )


def _shape(x: NDArray[np.float64], t: NDArray[np.float64], samples: int) -> NDArray[np.float64] | None:
    """Resample on normalised time, remove the mean and scale to unit RMS: position, size, duration gone.

    None for a path that does not move (RMS below 1 nm: rounding, no shape to compare)."""
    u = (t - t[0]) / (t[-1] - t[0])
    grid = np.linspace(0.0, 1.0, samples)
    res = np.stack([np.interp(grid, u, x[:, d]) for d in range(x.shape[1])], axis=1)
    res -= res.mean(axis=0)
    rms = math.sqrt(float(np.mean(np.sum(res**2, axis=1))))
    return res / rms if rms > 1e-9 else None


def recognize(
    demo: Demonstration, motions: Sequence[Motion], *, samples: int = 100, **clean_options: Any
) -> list[Match]:
    """Rank ``motions`` by how well their shape matches ``demo``, best (smallest distance) first.

    Both the cleaned demo and each motion's reproduction are resampled on normalised time and brought to
    zero mean and unit RMS, so position, amplitude and duration do not count; the distance is the RMS of
    the difference of those shapes (0 for the same shape, about 1.4 for unrelated ones; inf for a motion
    that does not move).
    """
    if not isinstance(demo, Demonstration):
        raise ValueError(f"demo: expected a Demonstration, got {type(demo).__name__}")
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 2:
        raise ValueError(f"samples: must be an integer >= 2, got {samples!r}")
    c = clean(demo, **clean_options)
    target = _shape(c.x, c.t, samples)
    assert target is not None  # clean() refuses a demonstration that does not move
    ranking: list[Match] = []
    for m in motions:
        if m.n_dims != demo.n_dims:
            raise ValueError(f"motions: {m.name!r} has {m.n_dims} dimensions, the demo {demo.n_dims}")
        roll = reproduce(m, dt=m.tau / (2 * samples))
        shape = _shape(roll.x, roll.t, samples)
        distance = (
            math.inf if shape is None else float(np.sqrt(np.mean(np.sum((shape - target) ** 2, axis=1))))
        )
        ranking.append(Match(m.name, distance))
    return sorted(ranking, key=lambda match: match.distance)
