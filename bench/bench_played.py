"""Played vs taught: does the arm play the path that was taught, within the limits, and how fast?

Each case is a demonstration rendered with the project's renderer (``dmpd.vision.render``: the stereo rig,
the red ball, 60 Hz with jitter), tracked, reconstructed and learned exactly as ``dmpctl teach`` does, and
played through the UDP simulated controller (``SimServer``, the MXT protocol over loopback, in a thread) by
the generator loop on the virtual clock; what is measured is the stream of positions the PC sent
(``SimServer.arrived``: the simulated controller runs its own clock in a thread, and on a loaded machine it
misses a packet now and then; the positions it took then show a skipped command as a spike of 1.2 V and 7 J
that the PC never sent). Cases: a lifted arc whose peak axis speed is 0.8x, 1.2x, 2x and 4x the velocity
limit, and two small loops whose taught peak acceleration is 1.3x and 2.2x the acceleration limit (at that
timing they are also 1.3x and 1.8x over the velocity limit).

Columns (per case, with temporal coupling on, and the baseline with it off in the same process):
- path: the largest distance of a position sent from the motion's own unconstrained reproduction
  (``dmpd.learn.reproduce`` at 0.5 ms, as a polyline), mm. Goal: <= 1 mm.
- stalls: times the speed fell below 1 % of the play's peak between the start of motion and the landing.
- play: seconds from the start of the DMP to the landing point (the command speed below 5 % of its peak).
- TOPP-RA: the fastest play of the reproduction's path (from rest to its own 5 % point) with the same
  per-axis velocity and acceleration limits and nowhere faster than taught (path velocity <= 1 in the
  reproduction's own time), by ``toppra``; play / TOPP-RA has the goal <= 1.05. Beside it the pure
  time-optimal duration (no taught-speed bound), for reference.
- optimum: the jerk-limited minimum-time play of the same segment with all three limits and the same bound
  (``bench.optimum``, direct collocation solved by IPOPT, independent of the daemon's time scaling); play /
  optimum has the goal <= 1.05. The section "over render seeds" reports it, worst and median, over several
  renderings of each case.
- limited: the fraction of cycles in which the ruckig limiter changed its target.
- landing: seconds from the 5 % point to the command at rest within 0.01 mm of the goal (rule: <= 0.5 s,
  and the speed never above 5 % again: "rises" counts the cycles where it was).
- v, a, j: the largest per-axis finite differences of the positions sent (stride 4 cycles) over the
  limits.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.optimum import reproduction_optimum
from dmpd import vision
from dmpd.config import Config, GeneratorConfig, RobotConfig, WorkspaceConfig
from dmpd.generator import GeneratorLoop, Mode, VirtualClock
from dmpd.learn import Demonstration, learn, reproduce
from dmpd.robot import MelfaDriver
from dmpd.robot.simserver import SimServer
from dmpd.testing.synthetic import distance_to_path, minimum_jerk
from dmpd.vision.render import Scene, demo_rig, irregular_times, render_recording

WS = WorkspaceConfig(min=(0.30, -0.22, 0.25), max=(0.47, 0.22, 0.52))
REST = 0.4  # s of rest before and after each demonstration
RED = ((170, 100, 60), (10, 255, 255))  # the daemon's default red (hue wrapping through 0)


def _arc(s: np.ndarray) -> np.ndarray:
    p = np.array([0.33, -0.15, 0.30]) + np.outer(s, [0.10, 0.30, 0.05])
    p[:, 2] += 0.12 * np.sin(np.pi * s)
    return p


def _loop(radius: float):
    def path(s: np.ndarray) -> np.ndarray:
        th = 2 * np.pi * s
        p = np.array([0.38, -0.10, 0.38]) + np.outer(s, [0.0, 0.20, 0.0])
        p[:, 1] += radius * np.sin(th)
        p[:, 2] += radius * (1 - np.cos(th))
        return p

    return path


def _timed(shape, peak: float, kind: str):
    """A path function of time: minimum-jerk timing whose peak axis speed (``kind`` "v") or peak axis
    acceleration ("a") is ``peak``, with REST s of rest at both ends; returns (path(t), move seconds)."""
    u = np.linspace(0.0, 1.0, 4001)
    s = minimum_jerk(u)
    p = shape(s)
    d1 = np.gradient(p, u, axis=0)
    if kind == "v":
        move = float(np.abs(d1).max() / peak)
    else:
        move = float(np.sqrt(np.abs(np.gradient(d1, u, axis=0)).max() / peak))

    def path(t: np.ndarray) -> np.ndarray:
        tau = np.clip((np.asarray(t, dtype=float) - REST) / move, 0.0, 1.0)
        return shape(minimum_jerk(tau))

    return path, move


def _teach(path, move: float, seed: int) -> object:
    """Render, track, reconstruct and learn (the teach pipeline on a rendered recording)."""
    rng = np.random.default_rng(seed)
    times = irregular_times(2 * REST + move, rng, rate=60.0, gaps=())
    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / "rec"
        scene = Scene(distractor_centre=None)
        render_recording(rec, demo_rig(320, 240), path, times, scene, seed=seed, png_compression=1)
        with vision.open_source(rec) as src:
            tracker = vision.BallTracker(vision.HsvThresholds(*RED))
            t, x, _ = vision.track_recording(src, None, tracker)
    return learn(Demonstration(t, x), f"case{seed}")


def _play(motion, coupling: bool, server: SimServer, puts: tuple = ()) -> dict:
    """Play from motion.x0 through the UDP simulated controller; ``puts``: (progress, key, JSON payload)
    applied once the DMP's phase passed that progress."""
    cfg = dataclasses.replace(
        Config(),
        workspace=WS,
        robot=RobotConfig(backend="melfa", port=server.port),
        generator=GeneratorConfig(temporal_coupling=coupling),
    )
    driver = MelfaDriver("127.0.0.1", server.port, cycle=cfg.robot.cycle, lost_after=cfg.robot.lost_after)
    loop = GeneratorLoop(cfg, driver, None, VirtualClock())
    loop.open()
    assert loop.play({"op": "play", "run_id": "b", "motion": motion.to_dict(), "start": list(motion.x0)})
    for _ in range(5000):
        if loop.mode == Mode.PLAYING:
            break
        loop.cycle()
    first = len(server.arrived) - 1
    limited = cycles = 0
    pending = list(puts)
    plans = None  # the coupling's count of profiles put in use, at the last put
    plan_cycles = []  # per put: cycles played on the old profile after it
    while loop.mode in (Mode.PLAYING, Mode.SETTLING) and cycles < 20000:
        if pending and loop.integ is not None and loop.integ.progress >= pending[0][0]:
            _, key, value = pending.pop(0)
            assert loop.apply_put(key, value.encode())
            plans = loop.coupling.plans if loop.coupling is not None else None
        loop.cycle()
        cycles += 1
        limited += bool(loop.limiter.limited)
        if plans is not None and loop.coupling is not None and loop.coupling.plans != plans:
            plan_cycles.append(loop.coupling.plan_cycles)
            plans = None
    for _ in range(30):
        loop.cycle()
    loop.finish()
    sent = np.array(server.arrived[first:], dtype=float)
    return {"p": sent, "limited": limited / max(cycles, 1), "mode": loop.mode.value, "plan": plan_cycles}


def _metrics(motion, p: np.ndarray, dt: float, limits) -> dict:
    roll = reproduce(motion, dt=0.0005, duration=4 * motion.tau)
    dist = distance_to_path(p, roll.x)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
    peak = float(speed.max())
    k_peak = int(speed.argmax())
    k5 = k_peak + int(np.nonzero(speed[k_peak:] < 0.05 * peak)[0][0])
    start = int(np.nonzero(speed > 0.01 * peak)[0][0])
    slow = speed[start:k5] < 0.01 * peak
    stalls = int((slow[1:] & ~slow[:-1]).sum())
    err = np.linalg.norm(p - motion.g, axis=1)
    rest = np.nonzero((err < 1e-5) & (np.arange(len(p)) > k5))[0]
    landing = (rest[0] - k5) * dt if len(rest) else float("inf")
    fd = []
    for k, lim in ((1, limits.velocity), (2, limits.acceleration), (3, limits.jerk)):
        d = np.abs(np.diff(p[::4], k, axis=0)).max(axis=0) / (4 * dt) ** k
        fd.append(float((d / np.asarray(lim)).max()))
    return {
        "path_mm": float(dist.max() * 1e3),
        "stalls": stalls,
        "play": (k5 + 1) * dt,
        "landing": landing,
        "rises": int((speed[k5:] > 0.05 * peak).sum()),
        "fd": fd,
        "roll": roll,
    }


def _topp(roll, limits, bound: bool) -> float:
    """TOPP-RA duration of the reproduction's path from rest to its 5 % point (path velocity <= 1 in the
    reproduction's own time when ``bound``)."""
    import toppra
    import toppra.algorithm
    import toppra.constraint

    speed = np.linalg.norm(roll.xd, axis=1)
    k_peak = int(speed.argmax())
    k5 = k_peak + int(np.nonzero(speed[k_peak:] < 0.05 * speed.max())[0][0])
    idx = np.arange(0, k5 + 1, 20)
    ss = roll.t[idx]
    ways = roll.x[idx]
    vlim = np.array([[-v, v] for v in limits.velocity])
    alim = np.array([[-a, a] for a in limits.acceleration])
    if bound:  # a fourth "joint" q4(s) = s with |dq4/dt| <= 1: the path velocity is the taught one at most
        ways = np.hstack([ways, ss[:, None]])
        vlim = np.vstack([vlim, [-1.0, 1.0]])
        alim = np.vstack([alim, [-1e6, 1e6]])
    path = toppra.SplineInterpolator(ss, ways)
    cons = [
        toppra.constraint.JointVelocityConstraint(vlim),
        toppra.constraint.JointAccelerationConstraint(alim),
    ]
    algo = toppra.algorithm.TOPPRA(cons, path, gridpoints=np.linspace(ss[0], ss[-1], 400))
    traj = algo.compute_trajectory(0.0, 0.0)
    return float(traj.duration)


def _cost_section(quick: bool) -> dict:
    """Compute time per cycle (the loop's own measure, I/O excluded) over whole plays of a demonstration at
    2x the velocity limit, on the in-process simulator and the virtual clock, with temporal coupling on and
    off in the same process; the time of temporal coupling's step in the cycle (``advance``), and of its
    planning in the idle time after the cycle (``plan_ahead``: the look-ahead and its profile, not in the
    cycle's compute), each timed around the calls, p50 / p99 over the cycles that make them."""
    from dmpd.generator import make_backend_for

    t = np.linspace(0.0, 1.0, 300)
    s = minimum_jerk(t)
    motion = learn(Demonstration(t * 0.8, _arc(s)), "cost", n_bases=20)
    rows = []
    repeats = 2 if quick else 6
    for coupling in (True, False):
        gen = GeneratorConfig(temporal_coupling=coupling)
        cfg = dataclasses.replace(Config(), workspace=WS, generator=gen)
        compute: list[np.ndarray] = []
        own: list[int] = []
        planning: list[int] = []
        for _ in range(repeats):
            loop = GeneratorLoop(cfg, make_backend_for(cfg), None, VirtualClock(), keep=4000)
            loop.open()
            plan_ahead = loop._plan_ahead

            def timed_plan(loop=loop, plan_ahead=plan_ahead, planning=planning) -> None:  # type: ignore[no-untyped-def]
                if loop.coupling is None or loop.coupling.planned:
                    return
                t0 = time.perf_counter_ns()
                plan_ahead()
                planning.append(time.perf_counter_ns() - t0)

            loop._plan_ahead = timed_plan  # type: ignore[method-assign]
            loop.play({"op": "play", "run_id": "c", "motion": motion.to_dict(), "start": list(motion.x0)})
            while loop.mode != Mode.PLAYING:
                loop.cycle()
            first = loop.stats.cycles
            c = loop.coupling
            if c is not None:
                advance = c.advance

                def timed_advance(elapsed: float, stop_factor: float = 1.0, advance=advance, own=own) -> None:  # type: ignore[no-untyped-def]
                    t0 = time.perf_counter_ns()
                    advance(elapsed, stop_factor)
                    own.append(time.perf_counter_ns() - t0)

                c.advance = timed_advance  # type: ignore[method-assign]
            while loop.mode in (Mode.PLAYING, Mode.SETTLING):
                loop.cycle()
            compute.append(loop.stats.all_compute[first : loop.stats.cycles])
        us = np.concatenate(compute) / 1e3
        p50, p99, pmax = np.percentile(us, [50, 99, 100])
        rows.append(
            [
                "on" if coupling else "off",
                len(us),
                f"{p50:.0f}",
                f"{p99:.0f}",
                f"{pmax:.0f}",
                _p50_p99(own),
                f"{_p50_p99(planning)} ({len(planning)} calls)" if planning else "-",
            ]
        )
    return {
        "title": "Played vs taught: generator compute per cycle",
        "note": " ".join(_cost_section.__doc__.split()),
        "columns": [
            "temporal coupling",
            "cycles",
            "p50 us",
            "p99 us",
            "max us",
            "coupling's advance p50 / p99 us",
            "coupling's planning (idle time) p50 / p99 us",
        ],
        "rows": rows,
    }


def _p50_p99(ns: list[int]) -> str:
    us = np.asarray(ns) / 1e3
    return f"{np.percentile(us, 50):.1f} / {np.percentile(us, 99):.1f}" if len(us) else "-"


def _puts_section(cases: list, limits, dt: float) -> dict:
    """Goal and tau puts mid-motion (at 40 % of the phase) on the same taught cases, coupling on and off."""
    rows = []
    for name, motion in cases:
        goal = np.asarray(motion.g, dtype=float)
        shifted = goal + np.array([0.0, 0.03, 0.02])
        new_goal = np.clip(shifted, np.add(WS.min, 0.01), np.subtract(WS.max, 0.01))
        roll = reproduce(motion, dt=0.0005, duration=4 * motion.tau)
        for label, put, target in (
            ("goal +3 cm y, +2 cm z", ("goal", json.dumps(new_goal.tolist())), new_goal),
            ("tau x0.7", ("tau", json.dumps(0.7 * motion.tau)), goal),
            ("tau x2", ("tau", json.dumps(2.0 * motion.tau)), goal),
        ):
            for coupling in (True, False):
                with SimServer(port=0, cycle=dt) as server:
                    played = _play(motion, coupling, server, puts=((0.4, *put),))
                p = played["p"]
                if len(p) < 3:  # no stream to measure (the arm faulted before it moved)
                    on = "on" if coupling else "off (phase stopping)"
                    rows.append([name, label, on, f"no motion (ended in {played['mode']})"] + ["-"] * 4)
                    print(" | ".join(str(c) for c in rows[-1]), flush=True)
                    continue
                path = f"{distance_to_path(p, roll.x).max() * 1e3:.2f}" if put[0] == "tau" else "-"
                fd = []
                for k, lim in ((2, limits.acceleration), (3, limits.jerk)):
                    d = np.abs(np.diff(p[::4], k, axis=0)).max(axis=0) / (4 * dt) ** k
                    fd.append(float((d / np.asarray(lim)).max()))
                rows.append(
                    [
                        name,
                        label,
                        "on" if coupling else "off (phase stopping)",
                        path,
                        f"{np.linalg.norm(p[-1] - target) * 1e3:.3f}",
                        f"{played['limited']:.3f}",
                        " / ".join(f"{f:.2f}" for f in fd),
                        " ".join(str(c) for c in played["plan"]) if coupling else "-",
                    ]
                )
                print(" | ".join(str(c) for c in rows[-1]), flush=True)
    return {
        "title": "Played vs taught: goal and tau puts mid-motion",
        "note": (
            "The same taught cases, a put at 40 % of the phase, through the UDP simulated controller. path: "
            "the largest distance of a position sent from the motion's own reproduction, mm (a tau put "
            "keeps the path, so it is the figure for tau; a goal put makes another path: '-'). final: "
            "distance of the last command from the goal, mm. limited: the fraction of cycles in which the "
            "ruckig limiter changed its target. a / j: the largest per-axis finite differences (stride 4 "
            "cycles) over the limits: a velocity jump would show as a > 1. put -> profile: the cycles played "
            "on the old profile after the put until the new one (planned in the idle time) is in use."
        ),
        "columns": [
            "demonstration",
            "put",
            "temporal coupling",
            "path mm",
            "final mm",
            "limited",
            "a / j",
            "put -> profile, cycles",
        ],
        "rows": rows,
    }


CASES = [
    ("arc, 0.8x V", _arc, 0.8, "v"),
    ("arc, 1.2x V", _arc, 1.2, "v"),
    ("arc, 2x V", _arc, 2.0, "v"),
    ("arc, 4x V", _arc, 4.0, "v"),
    ("loop r 3 cm, 1.3x A", _loop(0.03), 1.3, "a"),
    ("loop r 2 cm, 2.2x A", _loop(0.02), 2.2, "a"),
]


def _seeds_section(cases: list, limits, dt: float, seeds: int) -> dict:
    """Each case rendered, taught and played (coupling on) with render seeds 0 .. seeds - 1: the play against
    the jerk-limited optimum and TOPP-RA of its own reproduction, median and worst over the seeds."""
    rows = []
    for name, shape, ratio, kind in cases:
        peak = ratio * (limits.velocity[0] if kind == "v" else limits.acceleration[0])
        path, move = _timed(shape, peak, kind)
        per_seed = []
        for seed in range(seeds):
            motion = _teach(path, move, seed)
            with SimServer(port=0, cycle=dt) as server:
                played = _play(motion, True, server)
            m = _metrics(motion, played["p"], dt, limits)
            optimum = reproduction_optimum(m["roll"], limits).duration
            topp = _topp(m["roll"], limits, True)
            per_seed.append((m["play"] / optimum, m["play"] / topp, optimum, m, played["limited"]))
            print(
                f"{name} seed {seed}: play {m['play']:.2f} s, optimum {optimum:.2f} s, "
                f"TOPP-RA {topp:.2f} s, path {m['path_mm']:.2f} mm, stalls {m['stalls']}",
                flush=True,
            )
        by_opt = np.array([r[0] for r in per_seed])
        by_topp = np.array([r[1] for r in per_seed])
        worst = int(by_opt.argmax())
        rows.append(
            [
                name,
                seeds,
                f"{np.median([r[2] for r in per_seed]):.2f}",
                f"{np.median(by_opt):.3f}",
                f"{by_opt.max():.3f} (seed {worst})",
                f"{np.median(by_topp):.3f}",
                f"{by_topp.max():.3f}",
                f"{max(r[3]['path_mm'] for r in per_seed):.2f}",
                sum(r[3]["stalls"] for r in per_seed),
                f"{max(r[4] for r in per_seed):.3f}",
            ]
        )
        print(" | ".join(str(c) for c in rows[-1]), flush=True)
    return {
        "title": "Played vs the jerk-limited optimum, over render seeds",
        "note": " ".join(_seeds_section.__doc__.split())
        + " optimum: bench.optimum's minimum time (per-axis v, a, j and the taught path speed as bounds, "
        "rest to rest up to the reproduction's 5 % point, as TOPP-RA's column); play: to the play's own 5 % "
        "point; path: the largest distance from the reproduction, mm; stalls: summed over the seeds; "
        "limited: the largest fraction of cycles in which the ruckig limiter changed its target.",
        "columns": [
            "demonstration",
            "seeds",
            "optimum s, median",
            "play / optimum, median",
            "play / optimum, worst",
            "play / TOPP-RA, median",
            "play / TOPP-RA, worst",
            "path max mm, worst",
            "stalls",
            "limited, worst",
        ],
        "rows": rows,
    }


def run(quick: bool = False, seeds: int | None = None) -> list[dict]:
    """``seeds``: render seeds per case in the section "over render seeds" (default 8, 3 with ``quick``)."""
    cfg = Config()
    limits = cfg.limits
    dt = cfg.robot.cycle
    rows = []
    cases = CASES[1:4:2] if quick else CASES
    taught = []
    for seed, (name, shape, ratio, kind) in enumerate(cases):
        peak = ratio * (limits.velocity[0] if kind == "v" else limits.acceleration[0])
        path, move = _timed(shape, peak, kind)
        motion = _teach(path, move, seed)
        taught.append((name, motion))
        taught_v = float(np.abs(reproduce(motion, dt=0.001).xd).max() / limits.velocity[0])
        topp_bound = topp_free = optimum = None
        for coupling in (True, False):
            with SimServer(port=0, cycle=dt) as server:
                played = _play(motion, coupling, server)
            if len(played["p"]) < 3:  # no stream to measure: say so and go on with the other rows
                rows.append([name, "on" if coupling else "off (phase stopping)", f"{taught_v:.2f}"])
                rows[-1] += [f"no motion (ended in {played['mode']})"] + ["-"] * 11
                print(" | ".join(str(c) for c in rows[-1]), flush=True)
                continue
            m = _metrics(motion, played["p"], dt, limits)
            if topp_bound is None:
                topp_bound = _topp(m["roll"], limits, True)
                topp_free = _topp(m["roll"], limits, False)
                optimum = reproduction_optimum(m["roll"], limits).duration
            rows.append(
                [
                    name,
                    "on" if coupling else "off (phase stopping)",
                    f"{taught_v:.2f}",
                    f"{m['path_mm']:.2f}",
                    m["stalls"],
                    f"{m['play']:.2f}",
                    f"{topp_bound:.2f}",
                    f"{m['play'] / topp_bound:.3f}",
                    f"{topp_free:.2f}",
                    f"{played['limited']:.3f}",
                    f"{m['landing']:.3f}",
                    m["rises"],
                    " / ".join(f"{f:.2f}" for f in m["fd"]),
                    f"{optimum:.2f}",
                    f"{m['play'] / optimum:.3f}",
                ]
            )
            print(" | ".join(str(c) for c in rows[-1]), flush=True)
    return [
        _cost_section(quick),
        {
            "title": "Played vs taught (temporal coupling)",
            "note": __doc__.split("\n\n", 1)[1].strip(),
            "columns": [
                "demonstration",
                "temporal coupling",
                "taught peak axis speed / V",
                "path vs reproduction, max mm",
                "stalls",
                "play s",
                "TOPP-RA (<= taught speed) s",
                "play / TOPP-RA",
                "TOPP-RA time-optimal s",
                "limited",
                "landing s",
                "rises",
                "v / a / j (of limits)",
                "jerk-limited optimum s",
                "play / optimum",
            ],
            "rows": rows,
        },
        _puts_section(taught, limits, dt),
        _seeds_section(cases, limits, dt, (3 if quick else 8) if seeds is None else seeds),
    ]
