"""DMP engine benchmarks: ours against movement_primitives 0.9.1 and pydmps 0.2, in the same process.

Sections: online step time, fit time, whole-pipeline time, reproduction accuracy, integration error at
the control cycle, online goal/tau changes, and the thesis' section 7.2 / 7.3.2 tables on a parabola and
a line recorded at 15 Hz with 1 mm noise (synthetic, irregular, with gaps). Every peer gets the same
cleaned trajectory (our spline, uniform 5 ms grid) so that differences are the DMP's, not the cleaning's.
Timings are medians of batches; the machine is shared with other jobs, so ratios matter more than
absolute figures.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from dmpd.dmp import Integrator, alpha_for_final_phase, design_matrix, fit_weights, forcing_target, make_basis
from dmpd.learn import CleanDemo, clean, learn, reproduce
from dmpd.motion import Motion
from dmpd.testing.synthetic import synthetic_demonstration

DT = 0.0071
ALPHA = alpha_for_final_phase(0.01)


# -- peers ---------------------------------------------------------------------------------------------
def _mp() -> Any:
    try:
        import movement_primitives.dmp as mp_dmp
        from movement_primitives.dmp import _dmp as mp_internal
    except ImportError:  # bench extras not installed
        return None
    return mp_dmp, mp_internal


def _pydmps() -> Any:
    try:
        import pydmps
    except ImportError:
        return None
    return pydmps


def _mp_cython_step(mp_internal: Any) -> str:
    return "rk4-cython" if "rk4-cython" in mp_internal.DMP_STEP_FUNCTIONS else "rk4"


def _mp_fit(
    mp_dmp: Any, c: CleanDemo, n: int, K: float = 150.0, D: float | None = None, dt: float = DT
) -> Any:
    """movement_primitives DMP with our K, D (its form: tau^2 ydd = alpha_y (beta_y (g - y) - tau yd) + f)."""
    D = 2.0 * math.sqrt(K) if D is None else D
    d = mp_dmp.DMP(3, execution_time=c.duration, dt=dt, n_weights_per_dim=n, alpha_y=D, beta_y=K / D)
    d.imitate(c.t, c.x)
    d.configure(start_y=c.x[0], goal_y=c.x[-1])
    return d


def _mp_rollout(d: Any, run_t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    return d.open_loop(run_t=run_t)


def _pydmps_rollout(pydmps: Any, c: CleanDemo, n: int) -> tuple[np.ndarray, np.ndarray]:
    steps = round(c.duration / DT)
    d = pydmps.dmp_discrete.DMPs_discrete(n_dmps=3, n_bfs=n, dt=1.0 / steps)
    d.imitate_path(y_des=c.x.T)
    y, _, _ = d.rollout()
    return np.arange(y.shape[0]) * DT, y


# -- helpers -------------------------------------------------------------------------------------------
def _rmse(t: np.ndarray, x: np.ndarray, c: CleanDemo) -> float:
    rep = np.stack([np.interp(c.t, t, x[:, d]) for d in range(3)], axis=1)
    return float(np.sqrt(np.mean(np.sum((rep - c.x) ** 2, axis=1))))


def _ratio(ours: float, peer: float | None) -> str:
    if peer is None or not math.isfinite(peer) or ours == 0:
        return "-"
    return f"{peer / ours:.1f}x"


def _fmt(v: float | None, unit_scale: float = 1.0, digits: int = 3) -> str:
    return "-" if v is None else f"{v * unit_scale:.{digits}g}"


def _random_motion(n: int, seed: int = 0, tau: float = 3.5) -> Motion:
    rng = np.random.default_rng(seed)
    return Motion(
        "bench",
        rng.normal(0, 0.05, (3, n)),
        [150.0] * 3,
        [2 * math.sqrt(150.0)] * 3,
        ALPHA,
        make_basis(n, ALPHA),
        [0.35, -0.1, 0.25],
        [0.65, 0.0, 0.3],
        tau,
    )


# -- sections ------------------------------------------------------------------------------------------
def _interleaved(
    fns: dict[str, tuple[Callable[[], Any], int]], batches: int
) -> dict[str, tuple[float, float]]:
    """Seconds per call (median, best) over ``batches`` batches, the implementations taking turns batch by
    batch so that they share the machine's load alike."""
    per: dict[str, list[float]] = {name: [] for name in fns}
    for fn, _ in fns.values():
        fn()
    for _ in range(batches):
        for name, (fn, calls) in fns.items():
            t0 = time.perf_counter()
            for _ in range(calls):
                fn()
            per[name].append((time.perf_counter() - t0) / calls)
    return {name: (float(np.median(v)), float(np.min(v))) for name, v in per.items()}


def _timing_rows(
    times: dict[str, tuple[float, float]], ours: str, scale: float, unit: str
) -> list[list[str]]:
    rows = []
    for name, (median, best) in times.items():
        if name == ours:
            continue
        rows.append(
            [
                f"median {unit}",
                f"{times[ours][0] * scale:.3g}",
                name,
                f"{median * scale:.3g}",
                _ratio(times[ours][0], median),
            ]
        )
        rows.append(
            [
                f"best batch {unit}",
                f"{times[ours][1] * scale:.3g}",
                name,
                f"{best * scale:.3g}",
                _ratio(times[ours][1], best),
            ]
        )
    if len(times) == 1:
        rows.append([f"median {unit}", f"{times[ours][0] * scale:.3g}", "-", "-", "-"])
    return rows


def _step_section(quick: bool) -> dict:
    calls, batches = (500, 7) if quick else (2000, 31)
    integ = Integrator(_random_motion(25))

    def ours() -> None:
        if integ.t > 2.0 * integ.tau:
            integ.start()
        integ.step()

    fns: dict[str, tuple[Callable[[], Any], int]] = {"ours": (ours, calls)}
    mp = _mp()
    fn_name = "-"
    if mp is not None:
        mp_dmp, mp_internal = mp
        fn_name = _mp_cython_step(mp_internal)
        d = mp_dmp.DMP(3, execution_time=3.5, dt=DT, n_weights_per_dim=25)
        d.forcing_term.weights_[:] = np.random.default_rng(0).normal(0, 100, d.forcing_term.weights_.shape)
        d.configure(start_y=np.array([0.35, -0.1, 0.25]), goal_y=np.array([0.65, 0.0, 0.3]))
        state = {"y": d.start_y.copy(), "yd": np.zeros(3)}

        def peer() -> None:
            if d.t > 7.0:
                d.reset()
                state["y"], state["yd"] = d.start_y.copy(), np.zeros(3)
            state["y"], state["yd"] = d.step(state["y"], state["yd"], step_function=fn_name)

        fns[f"movement_primitives DMP.step ({fn_name})"] = (peer, calls)
    pyd = _pydmps()
    if pyd is not None:
        p = pyd.dmp_discrete.DMPs_discrete(n_dmps=3, n_bfs=25, dt=DT / 3.5)
        p.w = np.random.default_rng(0).normal(0, 100, p.w.shape)
        p.reset_state()

        def peer2() -> None:
            if p.cs.x < 1e-3:
                p.reset_state()
            p.step()

        fns["pydmps DMPs_discrete.step"] = (peer2, calls)
    return {
        "title": "DMP: one online step, 3-D, 25 bases",
        "note": "Microseconds per call; implementations take turns batch by batch. Ours is Integrator.step "
        "(exact first-order-hold discretisation, goal filter, phase, coupling bookkeeping). "
        f"movement_primitives: DMP.step with step_function={fn_name!r} (its wheel ships the compiled Cython "
        "module dmp_fast, so this is the Cython RK4). Ratio = peer / ours.",
        "columns": ["figure", "ours", "peer", "peer's", "ratio"],
        "rows": _timing_rows(_interleaved(fns, batches), "ours", 1e6, "us"),
    }


def _fit_section(quick: bool) -> dict:
    calls, batches = (5, 5) if quick else (20, 15)
    demo, _ = synthetic_demonstration("parabola", seed=1)
    c = clean(demo)
    grid = np.linspace(0.0, c.duration, 500)
    x = np.stack([np.interp(grid, c.t, c.x[:, d]) for d in range(3)], axis=1)
    basis = make_basis(50, ALPHA)
    K, D = np.full(3, 150.0), np.full(3, 2 * math.sqrt(150.0))

    def ours() -> np.ndarray:
        xd = np.gradient(x, grid, axis=0)
        xdd = np.gradient(xd, grid, axis=0)
        s = np.exp(-ALPHA * grid / c.duration)
        f = forcing_target(x, xd, xdd, s, c.duration, K, D, x[0], x[-1])
        return fit_weights(design_matrix(s, basis), f)

    fns: dict[str, tuple[Callable[[], Any], int]] = {"ours": (ours, calls)}
    mp = _mp()
    if mp is not None:
        d = mp[0].DMP(3, execution_time=c.duration, dt=DT, n_weights_per_dim=50)
        fns["movement_primitives DMP.imitate"] = (lambda: d.imitate(grid, x), calls)
    pyd = _pydmps()
    if pyd is not None:
        p = pyd.dmp_discrete.DMPs_discrete(n_dmps=3, n_bfs=50, dt=1.0 / 500)
        fns["pydmps imitate_path"] = (lambda: p.imitate_path(y_des=x.T), max(1, calls // 5))
    rows = _timing_rows(_interleaved(fns, batches), "ours", 1e3, "ms")
    pipe = _interleaved(
        {
            "clean": (lambda: clean(demo), 1),
            "learn25": (lambda: learn(demo, "p", n_bases=25), 1),
            "learn_auto": (lambda: learn(demo, "p"), 1),
        },
        3 if quick else 7,
    )
    for key, label in (
        ("clean", f"clean() of a {demo.t.size}-sample 15 Hz demo (outliers, 3 spline fits, trim) ms"),
        ("learn25", "learn(), 25 bases (clean + fit + fit-report rollout) ms"),
        ("learn_auto", "learn(), automatic basis count (a rollout per candidate) ms"),
    ):
        rows.append([label, f"{pipe[key][0] * 1e3:.1f}", "-", "-", "-"])
    return {
        "title": "DMP: fit (500 samples, 50 bases) and learning pipeline",
        "note": "Milliseconds. The fit rows take 500 uniform samples and differentiate them numerically, as "
        "the peers do (ours: np.gradient + f_target + ridge); learn() takes the raw irregular recording and "
        "derives from the smoothing spline. Ratio = peer / ours. movement_primitives' imitate calls a "
        "multi-threaded BLAS pseudo-inverse: on a loaded 2-core machine run with OPENBLAS_NUM_THREADS=1, "
        "else thread contention makes it ~20x slower than its real cost.",
        "columns": ["figure", "ours", "peer", "peer's", "ratio"],
        "rows": rows,
    }


def _accuracy_section(quick: bool) -> tuple[dict, dict]:
    shapes = ["parabola", "line"] if quick else ["parabola", "line", "s_curve", "zigzag"]
    rows_rep, rows_int = [], []
    mp, pyd = _mp(), _pydmps()
    for shape in shapes:
        demo, _ = synthetic_demonstration(shape, seed=5)
        c = clean(demo)
        m = learn(demo, shape, n_bases=25)
        r = reproduce(m, duration=c.duration)
        ours = _rmse(r.t, r.x, c)
        peer_mp = peer_py = None
        if mp is not None:
            d = _mp_fit(mp[0], c, 25)
            t_mp, y_mp = _mp_rollout(d)
            peer_mp = _rmse(t_mp, y_mp, c)
        if pyd is not None:
            t_py, y_py = _pydmps_rollout(pyd, c, 25)
            peer_py = _rmse(t_py, y_py, c)
        rows_rep.append(
            [
                shape,
                _fmt(ours, 1e3),
                _fmt(peer_mp, 1e3),
                _ratio(ours, peer_mp),
                _fmt(peer_py, 1e3),
                _ratio(ours, peer_py),
            ]
        )
        # integration error at the control cycle against a 0.1 ms reference of the same model
        fine = reproduce(m, dt=1e-4, duration=1.3 * m.tau)
        coarse = reproduce(m, dt=DT, duration=1.3 * m.tau)
        ref = np.stack([np.interp(coarse.t, fine.t, fine.x[:, k]) for k in range(3)], axis=1)
        err_ours = float(np.max(np.linalg.norm(coarse.x - ref, axis=1)))
        err_mp = None
        if mp is not None:
            d_fine = _mp_fit(mp[0], c, 25, dt=1e-4)
            t_f, y_f = d_fine.open_loop(run_t=1.3 * m.tau)
            d_coarse = _mp_fit(mp[0], c, 25, dt=DT)
            t_c, y_c = d_coarse.open_loop(run_t=1.3 * m.tau)
            ref_mp = np.stack([np.interp(t_c, t_f, y_f[:, k]) for k in range(3)], axis=1)
            err_mp = float(np.max(np.linalg.norm(y_c - ref_mp, axis=1)))
        rows_int.append([shape, _fmt(err_ours, 1e3, 3), _fmt(err_mp, 1e3, 3), _ratio(err_ours, err_mp)])
    rep = {
        "title": "DMP: reproduction RMSE of a rest-to-rest demo (25 bases)",
        "note": "RMSE (mm) of the reproduction at 7.1 ms against the cleaned demo (15 Hz, 1 mm noise, gaps). "
        "Peers get the same cleaned trajectory; pydmps works in its own normalised time.",
        "columns": ["demo", "ours mm", "movement_primitives mm", "ratio", "pydmps mm", "ratio"],
        "rows": rows_rep,
    }
    integ = {
        "title": "DMP: integration error at a 7.1 ms step against a 0.1 ms reference",
        "note": "Max position error (mm) of the same learned model integrated at 7.1 ms vs 0.1 ms, "
        "over 1.3 tau. "
        "movement_primitives: its default open_loop step function (RK4).",
        "columns": ["demo", "ours mm", "movement_primitives mm", "ratio"],
        "rows": rows_int,
    }
    return rep, integ


def _online_changes(m: Motion, kind: str, at: float = 0.5) -> tuple[float, float, float, float]:
    """Peak |acceleration|, |velocity change| in the cycle of the change and the largest elsewhere, final
    error after 3 tau."""
    integ = Integrator(m)
    goal = m.g.copy()
    change = round(at * m.tau / DT)
    vs, accs = [integ.xd.copy()], []
    for k in range(round(3.0 * m.tau / DT)):
        if k == change:
            if kind in ("goal", "both"):
                goal = m.g + np.array([0.05, 0.0, 0.0])
                integ.set_goal(goal)
            if kind in ("tau", "both"):
                integ.set_tau(1.5 * m.tau)
        integ.step()
        vs.append(integ.xd.copy())
        accs.append(np.linalg.norm(integ.xdd))
    dv = np.linalg.norm(np.diff(np.array(vs), axis=0), axis=1)
    elsewhere = float(np.delete(dv, change).max())
    return float(max(accs)), float(dv[change]), elsewhere, float(np.linalg.norm(integ.x - goal))


def _mp_online_changes(
    mp_dmp: Any, mp_internal: Any, c: CleanDemo, kind: str, at: float = 0.5
) -> tuple[float, float, float, float]:
    d = _mp_fit(mp_dmp, c, 25)
    fn = _mp_cython_step(mp_internal)
    goal = c.x[-1].copy()
    y, yd = c.x[0].copy(), np.zeros(3)
    change = round(at * c.duration / DT)
    vs = [yd.copy()]
    for k in range(round(3.0 * c.duration / DT)):
        if k == change:
            if kind in ("goal", "both"):
                goal = c.x[-1] + np.array([0.05, 0.0, 0.0])
                d.configure(goal_y=goal)
            if kind in ("tau", "both"):
                d.execution_time_ = 1.5 * c.duration
        y, yd = d.step(y, yd, step_function=fn)
        vs.append(yd.copy())
    dv = np.linalg.norm(np.diff(np.array(vs), axis=0), axis=1)
    elsewhere = float(np.delete(dv, change).max())
    return float(dv.max() / DT), float(dv[change]), elsewhere, float(np.linalg.norm(y - goal))


def _online_section(quick: bool) -> dict:
    demo, _ = synthetic_demonstration("parabola", seed=6)
    c = clean(demo)
    m = learn(demo, "p", n_bases=25)
    mp = _mp()
    rows = []
    for kind, label in (
        ("none", "no change"),
        ("goal", "goal +5 cm at t = tau/2"),
        ("tau", "tau x1.5 at tau/2"),
        ("both", "both at tau/2"),
    ):
        a, dv, dv_else, err = _online_changes(m, kind)
        pa = pdv = pdv_else = perr = None
        if mp is not None:
            pa, pdv, pdv_else, perr = _mp_online_changes(mp[0], mp[1], c, kind)
        rows.append(
            [
                label,
                f"{a:.3g}",
                _fmt(pa),
                f"{dv * 1e3:.3g} ({dv_else * 1e3:.3g})",
                "-" if pdv is None else f"{pdv * 1e3:.3g} ({pdv_else * 1e3:.3g})",
                f"{err * 1e3:.3g}",
                _fmt(perr, 1e3),
            ]
        )
    return {
        "title": "DMP: online changes mid-run (parabola, 25 bases)",
        "note": "Peak acceleration (m/s^2); velocity change in the cycle of the change, with the largest "
        "change in any other cycle in brackets (mm/s; a velocity jump shows as a first figure far above the "
        "second); final error after 3 tau (mm). Ours: set_goal goes through "
        "the goal filter; set_tau keeps dx/dt. movement_primitives: configure(goal_y), execution_time_.",
        "columns": [
            "change",
            "ours peak acc",
            "mp peak acc",
            "ours dv at change (elsewhere) mm/s",
            "mp dv at change (elsewhere) mm/s",
            "ours final err mm",
            "mp final err mm",
        ],
        "rows": rows,
    }


def _thesis_sections(quick: bool) -> list[dict]:
    mp = _mp()
    demos = {}
    for shape in ("parabola", "line"):
        demo, truth = synthetic_demonstration(shape, duration=3.5, noise=0.001, seed=7)
        demos[shape] = (demo, truth, clean(demo))

    def ours_rmse(shape: str, **kw: Any) -> tuple[float, Motion]:
        demo, _, c = demos[shape]
        m = learn(demo, shape, **kw)
        r = reproduce(m, duration=c.duration)
        return _rmse(r.t, r.x, c), m

    def peer_rmse(shape: str, n: int, K: float, D: float) -> float | None:
        if mp is None:
            return None
        c = demos[shape][2]
        t, y = _mp_rollout(_mp_fit(mp[0], c, n, K, D))
        return _rmse(t, y, c)

    shapes = ["parabola"] if quick else ["parabola", "line"]
    sections = []
    rows = []
    for shape in shapes:
        for K, D in ((70, 5), (70, 10), (70, 15), (150, 15), (150, 21), (150, 2 * math.sqrt(150))):
            o, _ = ours_rmse(shape, n_bases=9, K=K, D=D, width=10.0 * demos[shape][2].duration ** 2)
            p = peer_rmse(shape, 9, K, D)
            rows.append([shape, f"{K}/{D:.3g}", _fmt(o, 1e3), _fmt(p, 1e3), _ratio(o, p)])
    sections.append(
        {
            "title": "Thesis 7.2.1: spring K / damping D sweep (9 bases, width 10)",
            "note": "RMSE (mm) against the cleaned demo (15 Hz, 1 mm noise). Thesis width W (s^-2 in time) "
            "maps to our "
            "normalised-time width W T^2. Peer: movement_primitives with alpha_y = D, beta_y = K / D.",
            "columns": ["demo", "K/D", "ours mm", "mp mm", "ratio"],
            "rows": rows,
        }
    )
    rows = []
    for shape in shapes:
        for n in (3, 9, 20, None):
            o, m = ours_rmse(
                shape,
                n_bases=n,
                K=150.0,
                D=15.0,
                width=None if n is None else 10.0 * demos[shape][2].duration ** 2,
            )
            p = peer_rmse(shape, m.n_bases, 150.0, 15.0)
            rows.append(
                [
                    shape,
                    "auto" if n is None else str(n),
                    str(m.n_bases),
                    _fmt(o, 1e3),
                    _fmt(p, 1e3),
                    _ratio(o, p),
                ]
            )
    sections.append(
        {
            "title": "Thesis 7.2.2: number of bases (K 150, D 15, width 10; auto: smallest count within "
            "0.2 mm, "
            "default width)",
            "note": "RMSE (mm) against the cleaned demo. Peer with the same count.",
            "columns": ["demo", "bases asked", "bases used", "ours mm", "mp mm", "ratio"],
            "rows": rows,
        }
    )
    rows = []
    for shape in shapes:
        for w in (1.0, 10.0, 100.0):
            o, _ = ours_rmse(shape, n_bases=9, K=150.0, D=15.0, width=w * demos[shape][2].duration ** 2)
            p = peer_rmse(shape, 9, 150.0, 15.0)
            rows.append([shape, f"{w:g}", _fmt(o, 1e3), _fmt(p, 1e3), _ratio(o, p)])
    sections.append(
        {
            "title": "Thesis 7.2.2: basis width (9 bases, K 150, D 15)",
            "note": "RMSE (mm). The peer has no width in these units; its column is its own default "
            "(overlap 0.8).",
            "columns": ["demo", "width W", "ours mm", "mp (default width) mm", "ratio"],
            "rows": rows,
        }
    )
    rows = []
    for shape in shapes:
        for spacing in ("time", "phase"):
            for n in (9, 20):
                o, _ = ours_rmse(shape, n_bases=n, K=150.0, D=15.0, spacing=spacing)
                p = peer_rmse(shape, n, 150.0, 15.0)
                rows.append([shape, spacing, str(n), _fmt(o, 1e3), _fmt(p, 1e3), _ratio(o, p)])
    sections.append(
        {
            "title": "Thesis 7.2.3: centres equally spaced in time vs in phase (K 150, D 15, default widths)",
            "note": "RMSE (mm). The peer places its centres equally in time (its only option).",
            "columns": ["demo", "spacing", "bases", "ours mm", "mp mm", "ratio"],
            "rows": rows,
        }
    )
    rows = []
    _, truth, c = demos["line"]
    chord = c.x[-1] - c.x[0]
    chord /= np.linalg.norm(chord)

    def straightness(x: np.ndarray) -> float:
        rel = x - c.x[0]
        return float(np.max(np.linalg.norm(rel - np.outer(rel @ chord, chord), axis=1)))

    for label, K, D in (
        ("same gains 150/15", [150.0] * 3, [15.0] * 3),
        ("same gains 150/2sqrt(K)", [150.0] * 3, [2 * math.sqrt(150.0)] * 3),
        (
            "per axis K 150/300/300, D 2sqrt(K)",
            [150.0, 300.0, 300.0],
            [2 * math.sqrt(k) for k in (150, 300, 300)],
        ),
        ("per axis K 150/60/60, D 2sqrt(K)", [150.0, 60.0, 60.0], [2 * math.sqrt(k) for k in (150, 60, 60)]),
    ):
        m = learn(demos["line"][0], "line", n_bases=9, K=K, D=D)
        r = reproduce(m, duration=c.duration)
        peer = None
        if mp is not None:
            d = mp[0].DMP(
                3,
                execution_time=c.duration,
                dt=DT,
                n_weights_per_dim=9,
                alpha_y=np.array(D),
                beta_y=np.array(K) / np.array(D),
            )
            d.imitate(c.t, c.x)
            d.configure(start_y=c.x[0], goal_y=c.x[-1])
            t_mp, y_mp = d.open_loop()
            peer = (_rmse(t_mp, y_mp, c), straightness(y_mp), float(np.linalg.norm(y_mp[-1] - c.x[-1])))
        ours = (_rmse(r.t, r.x, c), straightness(r.x), float(np.linalg.norm(r.x[-1] - c.x[-1])))
        rows.append(
            [
                label,
                _fmt(ours[0], 1e3),
                _fmt(None if peer is None else peer[0], 1e3),
                _fmt(ours[1], 1e3),
                _fmt(straightness(c.x), 1e3),
                _fmt(None if peer is None else peer[1], 1e3),
                _fmt(ours[2], 1e3),
                _fmt(None if peer is None else peer[2], 1e3),
            ]
        )
    sections.append(
        {
            "title": "Thesis 7.3.2: line motion with per-axis gains (9 bases)",
            "note": "RMSE (mm) against the cleaned demo, largest distance from the straight start-goal "
            "chord (mm; the "
            "demo's own column is the noise/smoothing floor), distance from the goal at t = tau (mm).",
            "columns": [
                "gains",
                "ours rmse",
                "mp rmse",
                "ours off-line",
                "demo off-line",
                "mp off-line",
                "ours goal err at tau",
                "mp goal err at tau",
            ],
            "rows": rows,
        }
    )
    return sections


def run(quick: bool = False) -> list[dict]:
    """All DMP sections (see the module docstring); ``quick`` cuts repetitions and demo shapes."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sections = [_step_section(quick), _fit_section(quick)]
        sections += list(_accuracy_section(quick))
        sections.append(_online_section(quick))
        sections += _thesis_sections(quick)
    return sections
