"""Generator timing: cycle lateness, compute per cycle and put-to-command latency, with baselines.

Each run is a fresh generator process (multiprocessing "spawn", as the daemon starts it) running
``GeneratorLoop`` with the in-process simulated controller, playing a slow motion while this process puts a
new goal on ``dmp/goal`` every ~100 ms (random phase) over a real Zenoh session on loopback. The put carries
its CLOCK_MONOTONIC time as attachment; the loop records the time from it to the first command sent after
the goal was applied (the first changed command: the goal filter moves the DMP's acceleration at once).

Loops compared in the same run, same code per cycle, only the wait differs:
- ``ours``: clock_nanosleep(TIMER_ABSTIME) to 100 us before the deadline, then spin;
- ``ours, run record on``: the same, the cycle also packing its record into the run record's ring;
- ``time.sleep``: time.sleep to the same absolute deadline;
- ``asyncio.sleep``: an asyncio loop awaiting asyncio.sleep to the deadline, as if the loop ran in the daemon.
Load: none, or the daemon's tracking of a recording at full rate in another process (the shipped
recording through ``dmpd.vision.track_recording``: PNG decode, the ball tracker on both cameras, stereo).

Lateness is wake-up minus deadline; a wake-up later than a cycle counts the skipped cycles as missed.
Compute is the cycle's own work (inputs, DMP, limiter, publishing), without the simulated controller's
model, which runs in the cycle here but in the controller on a real robot.

The run record's cost (``_record_ab``, the section "Run record's cost ..."; alone: ``python -m
bench.bench_generator record [--quick]``, ~1 min quick, ~4 min full on the 2-core VM): issue 23 asks that
the cycle's compute p99 with the record on stay within 5 % of the same loop's with it off. Two loops in
this process, as the generator builds them (in-process simulated controller, virtual clock, gc frozen and
disabled), one without a ring and one with, play the same motion with the same goal puts (each on its own
keys), taking turns in rounds of 60 cycles (600 rounds, 100 quick; the order alternated round by round, so
that a slow drift of the machine's load falls on both alike), the first rounds (30, 10 quick) left out as
warm-up; temporal coupling off and on. The compute is the loop's own (wake-up to the end of the record,
robot I/O excluded, as ``CycleStats`` records it). Per case: p50 and p99 of each loop, the ratios on / off
with the 95 % interval of a paired bootstrap over the rounds (the same rounds resampled for both), and the
record's own part: the compute minus the compute the record carries (measured just before it), so no timer
of the bench's is in the cycle. ``_ab_rounds`` takes any loop classes (a variant of a part against
another). A full run (load average 1.6-1.7, other work on both cores): p99 ratio 1.036 [1.015, 1.063]
coupling off, 1.021 [0.996, 1.050] on; p50 ratio 1.082 / 1.054; the record's part p50 8.2 / 10.8 us, p99
17.0 / 26.5 us (docs/generator.md, "The cycle's cost").
"""

from __future__ import annotations

import asyncio
import dataclasses
import gc
import multiprocessing
import os
import random
import socket
import time
from typing import Any

import numpy as np

PERIODS = (0.0071, 0.0035)
METHODS = ("ours", "ours, run record on", "time.sleep", "asyncio.sleep")
GOALS = ([0.40, 0.10, 0.40], [0.33, -0.10, 0.32])


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _motion_dict() -> dict:
    from dmpd.learn import Demonstration, learn
    from dmpd.testing.synthetic import minimum_jerk

    t = np.linspace(0.0, 3.0, 150)
    s = minimum_jerk(t / 3)
    x = np.array([0.33, -0.10, 0.32]) + np.outer(s, [0.07, 0.2, 0.08])
    x[:, 2] += 0.05 * np.sin(np.pi * s)
    m = learn(Demonstration(t, x), "bench", n_bases=15)
    return m.to_dict()


def _child(period: float, method: str, seconds: float, endpoint: str, motion: dict, conn: Any) -> None:
    import zenoh

    from dmpd.bus.session import client_config
    from dmpd.config import Config, GeneratorConfig, RobotConfig, WorkspaceConfig
    from dmpd.generator import GeneratorLoop, make_backend_for
    from dmpd.generator.record import CycleRing, ring_size
    from dmpd.generator.stats import CycleStats
    from dmpd.generator.timing import RealClock, configure_realtime

    cfg = dataclasses.replace(
        Config(),
        robot=RobotConfig(cycle=period),
        workspace=WorkspaceConfig(min=(0.30, -0.22, 0.25), max=(0.47, 0.22, 0.52)),
        generator=GeneratorConfig(),
    )
    warnings = configure_realtime(cfg.generator.priority, cfg.generator.cpu)
    session = zenoh.open(client_config([endpoint]))
    n = int(seconds / period) + 10
    ours = method.startswith("ours")
    clock = RealClock() if ours else RealClock(spin_ns=0, use_nanosleep=False)
    ring = CycleRing(bytearray(ring_size()), init=True) if method == "ours, run record on" else None
    loop = GeneratorLoop(cfg, make_backend_for(cfg), session, clock, keep=n, ring=ring)
    loop.open()
    start = [0.33, -0.10, 0.32]
    loop.play({"op": "play", "run_id": "bench", "motion": motion, "start": start, "tau": seconds + 30.0})
    while loop.mode.value != "PLAYING":  # the approach from the home pose is not what is measured
        loop.cycle()
    loop.stats = CycleStats(keep=n)
    conn.send("ready")
    end = time.monotonic_ns() + int(seconds * 1e9)
    if method == "asyncio.sleep":

        async def run() -> None:
            while time.monotonic_ns() < end:
                await asyncio.sleep(max(0.0, (loop.next_deadline - time.monotonic_ns()) / 1e9))
                loop.after_wake()

        asyncio.run(run())
    else:
        while time.monotonic_ns() < end:
            loop.cycle()
    st = loop.stats
    k = min(st.cycles, n)
    conn.send(
        {
            "late": st.all_late[:k].copy(),
            "compute": st.all_compute[:k].copy(),
            "misses": st.misses,
            "cycles": st.cycles,
            "put": list(st.put_latency),
            "mode": loop.mode.value,
            "warnings": warnings,
        }
    )
    loop.finish()
    loop.close()
    session.close()


def _load(stop: Any) -> None:
    """The daemon's teaching work in another process: the shipped recording (PNG decode, ball tracker on
    both 640x480 cameras, triangulation) through ``track_recording``, again and again, at full rate."""
    from dmpd.vision import DEMO_SAMPLE_REGION, demo_recording, open_source, track_recording

    while not stop.is_set():
        track_recording(open_source(demo_recording()), None, DEMO_SAMPLE_REGION)


def _run_one(period: float, method: str, loaded: bool, seconds: float, motion: dict) -> dict:
    import zenoh

    from dmpd.bus.session import daemon_config
    from dmpd.config import ZenohConfig

    ctx = multiprocessing.get_context("spawn")
    endpoint = _free_endpoint()
    peer = zenoh.open(daemon_config(ZenohConfig(listen=(endpoint,))))
    stop = ctx.Event()
    load = ctx.Process(target=_load, args=(stop,), daemon=True) if loaded else None
    if load is not None:
        load.start()
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_child, args=(period, method, seconds, endpoint, motion, child))
    proc.start()
    try:
        if not parent.poll(60):
            raise RuntimeError("the generator did not start")
        parent.recv()
        pub = peer.declare_publisher("dmp/goal")
        rnd = random.Random(1)
        end = time.monotonic() + seconds - 0.2
        k = 0
        while time.monotonic() < end:
            time.sleep(0.08 + 0.04 * rnd.random())
            pub.put(str(GOALS[k % 2]), attachment=time.monotonic_ns().to_bytes(8, "little"))
            k += 1
        if not parent.poll(seconds + 60):
            raise RuntimeError("the generator did not report")
        result = parent.recv()
        proc.join(10)
    finally:
        if proc.is_alive():
            proc.terminate()
        stop.set()
        if load is not None:
            load.join(5)
        peer.close()
    result["puts"] = k
    return result


def _row(period: float, loaded: bool, method: str, r: dict) -> list:
    late = r["late"] / 1e3
    comp = r["compute"] / 1e3
    put = np.array(r["put"]) / 1e6
    p = np.percentile(late, (50, 99, 99.9)) if late.size else (np.nan,) * 3
    c = np.percentile(comp, (50, 99)) if comp.size else (np.nan,) * 2
    q = np.percentile(put, (50, 99)) if put.size else (np.nan,) * 2
    return [
        f"{period * 1e3:.1f}",
        "tracking a recording" if loaded else "none",
        method,
        f"{p[0]:.0f}",
        f"{p[1]:.0f}",
        f"{p[2]:.0f}",
        f"{late.max():.0f}",
        r["misses"],
        r["cycles"],
        f"{c[0]:.0f}",
        f"{c[1]:.0f}",
        f"{q[0]:.2f}",
        f"{q[1]:.2f}",
        f"{put.size}/{r['puts']}",
    ]


def _udp_controller(cycle: float, conn: Any) -> None:
    """The UDP simulated controller (the MXT protocol on loopback) in a process of its own, as a robot is:
    its model neither runs in the generator's cycle nor shares its CPU caches. A fresh controller (and port)
    for each request on ``conn``, until it closes."""
    from dmpd.robot.simserver import SimServer

    server = None
    try:
        while conn.recv():
            if server is not None:
                server.stop()
            server = SimServer(port=0, cycle=cycle).start()
            conn.send(server.port)
    except EOFError:
        pass
    finally:
        if server is not None:
            server.stop()


def _cycle_loop(
    motion: dict,
    cycles: int,
    coupling: bool,
    session: Any,
    conn: Any,
    port: int | None = None,
    record: bool = False,
    prefix: str = "dmp",
    tau: float = 60.0,
    loop_class: Any = None,
) -> Any:
    """A loop as the generator process builds it (bus session, pipe, no record of the commands), playing
    the bench's slow motion, past its approach; the in-process simulated controller, or with ``port`` the
    UDP one there. ``record``: with the run record's ring (as the daemon gives it; nobody drains it here,
    the cycle's side costs the same either way). ``prefix``: its keys (loops side by side on one session
    each take their own goal puts); ``tau``: the play's duration (s); ``loop_class``: GeneratorLoop or a
    subclass (a variant of a part to compare)."""
    from dmpd.config import Config, GeneratorConfig, RobotConfig, WorkspaceConfig, ZenohConfig
    from dmpd.generator import GeneratorLoop, VirtualClock, make_backend_for
    from dmpd.generator.record import CycleRing, ring_size
    from dmpd.generator.stats import CycleStats
    from dmpd.robot.sim import InProcessSim

    cfg = dataclasses.replace(
        Config(),
        workspace=WorkspaceConfig(min=(0.30, -0.22, 0.25), max=(0.47, 0.22, 0.52)),
        generator=GeneratorConfig(temporal_coupling=coupling),
        zenoh=ZenohConfig(prefix=prefix),
    )
    if port is not None:
        cfg = dataclasses.replace(cfg, robot=RobotConfig(backend="melfa", port=port))
    backend = make_backend_for(cfg)
    if isinstance(backend, InProcessSim):
        backend.controller.record = False
    ring = CycleRing(bytearray(ring_size()), init=True) if record else None
    cls = GeneratorLoop if loop_class is None else loop_class
    loop = cls(cfg, backend, session, VirtualClock(), conn, keep=cycles, ring=ring)
    loop.open()
    loop.play({"op": "play", "run_id": "c", "motion": motion, "start": [0.33, -0.10, 0.32], "tau": tau})
    for _ in range(round(10.0 / loop.dt)):  # the approach (a FAULT on a loaded machine never ends it)
        if loop.mode.value == "PLAYING":
            break
        loop.cycle()
    else:
        loop.finish()
        loop.close()
        raise _NotStarted(f"the bench's play did not start: {loop.mode.value} ({loop.fault})")
    loop.stats = CycleStats(keep=cycles)
    return loop


class _NotStarted(RuntimeError):
    """The bench's play faulted in its approach (the UDP simulator starved on a loaded machine)."""


def _cycles(loop: Any, cycles: int, goal_pub: Any, reader: Any, after: Any = None) -> None:
    """``cycles`` cycles with gc frozen and disabled, as the generator process runs them; a goal put on the
    bus every 15 cycles (taken by the cycle's own poll), the pipe drained between cycles."""
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        for k in range(cycles):
            if k % 15 == 0:
                goal_pub.put(str(GOALS[(k // 15) % 2]))
            loop.cycle()
            if after is not None:
                after()
            while reader.poll():
                reader.recv()
    finally:
        gc.enable()
        gc.unfreeze()


def _timed_parts(loop: Any) -> tuple[dict[str, list[int]], Any]:
    """Wrap the cycle's parts of ``loop`` with perf_counter_ns; returns the per-cycle sums (filled by the
    returned ``collect``, to call after each cycle: a part that did not run in a cycle adds nothing)."""
    acc: dict[str, int] = {}
    parts: dict[str, list[int]] = {}

    def timed(name: str, fn: Any) -> Any:
        parts[name] = []
        acc[name] = 0

        def call(*args: Any) -> Any:
            t0 = time.perf_counter_ns()
            out = fn(*args)
            acc[name] += time.perf_counter_ns() - t0
            return out

        return call

    integ, lim, stats = loop.integ, loop.limiter, loop.stats
    loop._poll_bus = timed("bus inputs (poll, goal put applied)", loop._poll_bus)
    loop.apply_put = timed("goal put applied (set_goal, look-ahead restart)", loop.apply_put)
    if loop.coupling is not None:
        cp = loop.coupling
        cp.plan_ahead = timed("temporal coupling planning (idle time: look-ahead, profile)", cp.plan_ahead)
        cp.scout.step = timed("look-ahead DMP steps (scout)", cp.scout.step)
        cp.advance = timed("temporal coupling advance (r, DMP steps, interpolation)", cp.advance)
    integ.step = timed("DMP step", integ.step)
    lim.follow = timed("limiter (follow)", lim.follow)
    loop._tracking_error = timed("tracking error", loop._tracking_error)
    loop._reply = timed("feedback (reply vs model)", loop._reply)
    loop._publish_state = timed(f"state published (every {loop._state_every} cycles)", loop._publish_state)
    loop._emit_status = timed(f"status to the daemon (every {loop._status_every} cycles)", loop._emit_status)
    stats.summary = timed(f"stats summary (every {loop._stats_every} cycles)", stats.summary)
    stats.record = timed("stats record", stats.record)
    if loop.ring is not None:
        loop._record_cycle = timed("run record (packed into the ring)", loop._record_cycle)

    def collect() -> None:
        for name, ns in acc.items():
            if ns:
                parts[name].append(ns)
                acc[name] = 0

    return parts, collect


def _compute_back_to_back(motion: dict, cycles: int) -> list[list]:
    """The cycle and its parts timed in-process with the virtual clock (no sleeping), temporal coupling off
    and on. The whole cycle is timed by the loop itself in a run without wrappers, with the in-process
    simulated controller (warm: the reply is there at once) and with the UDP one in another process (the
    cycle waits for each reply as with a robot); the parts in a second run with the in-process one, each
    wrapped with perf_counter_ns and summed per cycle (over the cycles it ran in)."""
    import zenoh

    from dmpd.bus.session import daemon_config
    from dmpd.config import RobotConfig, ZenohConfig

    session = zenoh.open(daemon_config(ZenohConfig(listen=(_free_endpoint(),))))
    reader, conn = multiprocessing.Pipe()
    ctx = multiprocessing.get_context("spawn")
    sim_end, sim_child = ctx.Pipe()
    sim = ctx.Process(target=_udp_controller, args=(RobotConfig().cycle, sim_child), daemon=True)
    sim.start()
    rows: list[list] = []

    def controller_port() -> int:
        sim_end.send(True)
        if not sim_end.poll(60):
            raise RuntimeError("the UDP simulated controller did not start")
        return sim_end.recv()

    try:
        for where, udp in (("in-process simulator", False), ("UDP simulator (another process)", True)):
            for coupling in (False, True):
                on = "on" if coupling else "off"
                # the run record off and on, twice in turn, in the same run: its cost against the noise
                for record in (False, True, False, True):
                    for attempt in range(3):  # a fresh controller for a play that faulted in its approach
                        p = controller_port() if udp else None
                        try:
                            loop = _cycle_loop(motion, cycles, coupling, session, conn, p, record)
                            break
                        except _NotStarted:
                            if attempt == 2:
                                raise
                        finally:
                            while reader.poll():
                                reader.recv()
                    goal_pub = session.declare_publisher(loop.keys.goal)
                    _cycles(loop, cycles, goal_pub, reader)
                    whole = loop.stats.all_compute[:cycles]
                    what = "run record " + ("on" if record else "off")
                    rows.append(
                        [
                            where,
                            on,
                            f"whole cycle (no controller model), {what}",
                            f"{cycles}/{cycles}",
                            *_p(whole),
                        ]
                    )
                    loop.finish()
                    loop.close()
                    goal_pub.undeclare()
                if udp:
                    continue  # the parts once, warm (the in-process simulator: no wait for a reply)
                loop = _cycle_loop(motion, cycles, coupling, session, conn, record=True)
                parts, collect = _timed_parts(loop)
                goal_pub = session.declare_publisher(loop.keys.goal)
                _cycles(loop, cycles, goal_pub, reader, collect)
                loop.finish()
                loop.close()
                goal_pub.undeclare()
                rows += [
                    [where, on, k, f"{len(v)}/{cycles}", *_p(np.array(v))] for k, v in parts.items() if v
                ]
    finally:
        sim_end.close()
        sim.join(10)
        session.close()
        reader.close()
        conn.close()
    return rows


RECORD_VARIANTS = (("run record off", False, None), ("run record on", True, None))
"""The A/B of the run record's cost: (name, with the ring, loop class: None for GeneratorLoop)."""


def _ab_rounds(
    motion: dict, coupling: bool, variants: Any, rounds: int, round_cycles: int
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Loops side by side in this process, one per variant (``(name, record, loop_class)``), each as
    ``_cycle_loop`` builds it (the in-process simulated controller, its own keys on one Zenoh session, its
    own pipe), playing the same motion with the same goal puts (one every 15 of its cycles); they take
    turns in ``rounds`` rounds of ``round_cycles`` cycles each, the order rotated and reversed round by
    round, so that a slow drift of the machine's load falls on all alike. The compute is the loop's own
    (``CycleStats``, as the generator measures it: wake-up to the end of the record, robot I/O excluded).
    Returns the compute and the run record's part (ns, shape (variants, rounds, round_cycles); the part is
    the compute minus the ``compute_ns`` the record carries, which the loop measured just before it: the
    record's cost as the cycle's compute counts it, with no timer of the bench's in the cycle; 0 without a
    ring) and each loop's mode at the end (PLAYING: the whole run was the play)."""
    import zenoh

    from dmpd.bus.session import daemon_config
    from dmpd.config import RobotConfig, ZenohConfig
    from dmpd.generator.record import FLAG_EXTRA

    total = rounds * round_cycles
    n = len(variants)
    compute = np.zeros((n, rounds, round_cycles), dtype=np.int64)
    part = np.zeros_like(compute)
    session = zenoh.open(daemon_config(ZenohConfig(listen=(_free_endpoint(),))))
    loops: list[Any] = []
    pubs: list[Any] = []
    pipes = [multiprocessing.Pipe() for _ in variants]
    try:
        for i, (_, record, cls) in enumerate(variants):
            reader, conn = pipes[i]
            tau = total * RobotConfig().cycle * 1.5 + 20.0  # (the play outlasts the rounds, slowed or not)
            loop = _cycle_loop(motion, total, coupling, session, conn, None, record, f"ab{i}/dmp", tau, cls)
            loops.append(loop)
            pubs.append(session.declare_publisher(loop.keys.goal))
            while reader.poll():
                reader.recv()
        done = [0] * n
        for r in range(rounds):
            order = [(j + r) % n for j in range(n)]
            if (r // n) % 2:
                order.reverse()
            for i in order:
                loop, pub, reader = loops[i], pubs[i], pipes[i][0]
                start = done[i]
                gc.collect()
                gc.freeze()
                gc.disable()
                try:
                    for k in range(start, start + round_cycles):
                        if k % 15 == 0:
                            pub.put(str(GOALS[(k // 15) % 2]))
                        loop.cycle()
                        while reader.poll():
                            reader.recv()
                finally:
                    gc.enable()
                    gc.unfreeze()
                done[i] = start + round_cycles
                compute[i, r] = loop.stats.all_compute[start : start + round_cycles]
                if loop.ring is not None:
                    records, _ = loop.ring.take()
                    before = [v[3] for v in records if not v[6] & FLAG_EXTRA][-round_cycles:]
                    part[i, r] = compute[i, r] - np.array(before, dtype=np.int64)
        modes = [loop.mode.value for loop in loops]
    finally:
        for loop, pub in zip(loops, pubs, strict=False):
            loop.finish()
            loop.close()
            pub.undeclare()
        session.close()
        for reader, conn in pipes:
            reader.close()
            conn.close()
    return compute, part, modes


def _bootstrap_ratio(a: np.ndarray, b: np.ndarray, resamples: int = 2000, seed: int = 1) -> np.ndarray:
    """95 % intervals of the ratios p50(a) / p50(b) and p99(a) / p99(b) (rows: p50, p99; columns: low,
    high), ``a`` and ``b`` of shape (rounds, cycles): rounds resampled with replacement, the same rounds
    for both (a round of one ran next to the same round of the other: the pairing keeps the drift out)."""
    rng = np.random.default_rng(seed)
    rounds = a.shape[0]
    ratios = np.empty((2, resamples))
    chunk = 100
    for b0 in range(0, resamples, chunk):
        m = min(chunk, resamples - b0)
        idx = rng.integers(0, rounds, size=(m, rounds))
        pa = np.percentile(a[idx].reshape(m, -1), (50, 99), axis=1)
        pb = np.percentile(b[idx].reshape(m, -1), (50, 99), axis=1)
        ratios[:, b0 : b0 + m] = pa / pb
    return np.percentile(ratios, (2.5, 97.5), axis=1).T


def _record_ab(motion: dict, quick: bool, variants: Any = RECORD_VARIANTS) -> dict:
    """The run record's cost against the 5 % of issue 23: the whole cycle's compute with the record off and
    on, A/B in rounds (``_ab_rounds``), temporal coupling off and on; the first rounds (warm-up) left out."""
    rounds, round_cycles, warm = (100, 60, 10) if quick else (600, 60, 30)
    rows: list[list[Any]] = []
    modes: set[str] = set()
    for coupling in (False, True):
        compute, part, end = _ab_rounds(motion, coupling, variants, rounds, round_cycles)
        modes.update(end)
        compute, part = compute[:, warm:] / 1e3, part[:, warm:] / 1e3
        base = np.percentile(compute[0], (50, 99))
        for i, (name, record, _) in enumerate(variants):
            p = np.percentile(compute[i], (50, 99))
            if i:
                ci = _bootstrap_ratio(compute[i], compute[0])
                ratio = [f"{p[q] / base[q]:.3f} [{ci[q, 0]:.3f}, {ci[q, 1]:.3f}]" for q in (0, 1)]
            else:
                ratio = ["-", "-"]
            rec = np.percentile(part[i], (50, 99)) if record else None
            rows.append(
                [
                    "on" if coupling else "off",
                    name,
                    f"{compute[i].size}",
                    f"{p[0]:.1f}",
                    f"{p[1]:.1f}",
                    *ratio,
                    f"{rec[0]:.1f}" if rec is not None else "-",
                    f"{rec[1]:.1f}" if rec is not None else "-",
                ]
            )
    played = "the play ran through every round" if modes == {"PLAYING"} else f"modes at the end: {modes}"
    return {
        "title": "Run record's cost: the cycle's compute with the record off and on, A/B in rounds",
        "note": f"In one process, loops side by side as the generator process builds them (in-process "
        f"simulated controller, virtual clock, gc frozen and disabled), one per row, playing the same motion"
        f" with the same goal puts (one every 15 cycles, each loop on its own keys), taking turns in "
        f"{rounds} rounds of {round_cycles} cycles (the order alternated round by round), the first {warm} "
        f"rounds left out (warm-up); {played}. Compute as the generator measures it (wake-up to the end of "
        f"the record, robot I/O excluded), us. Ratios against the first row of its coupling, with the 95 % "
        f"interval of a paired bootstrap over the rounds (2000 resamples). The record's part: the compute "
        f"minus what the record carries as the compute before it (no timer of the bench's in the cycle). "
        f"Goal (issue 23): p99 ratio <= 1.05. Load average {os.getloadavg()[0]:.2f} when written.",
        "columns": [
            "temporal coupling",
            "loop",
            "cycles",
            "p50 us",
            "p99 us",
            "ratio p50 [95 % CI]",
            "ratio p99 [95 % CI]",
            "record part p50 us",
            "record part p99 us",
        ],
        "rows": rows,
    }


def _p(ns: np.ndarray) -> list[str]:
    p = np.percentile(ns / 1e3, (50, 99))
    return [f"{p[0]:.1f}", f"{p[1]:.1f}"]


def _empty_loop(period: float, seconds: float, cpu: int | None, conn: Any) -> None:
    """The machine's floor: the same wait (SCHED_FIFO, absolute deadline, spin) around no work at all."""
    from dmpd.generator.timing import RealClock, configure_realtime

    warnings = configure_realtime(50, cpu)
    clock, step = RealClock(), int(period * 1e9)
    late = np.empty(int(seconds / period))
    deadline = clock.now_ns() + step
    for i in range(late.size):
        clock.sleep_until(deadline)
        late[i] = clock.now_ns() - deadline
        deadline += step
    conn.send({"late_us": late / 1000.0, "warnings": warnings})


def _floor_rows(seconds: float) -> list[list[Any]]:
    ctx = multiprocessing.get_context("spawn")
    rows = []
    last_cpu = (os.cpu_count() or 1) - 1
    for period in PERIODS:
        for cpu in (None, last_cpu):
            parent, child = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_empty_loop, args=(period, seconds, cpu, child))
            proc.start()
            r = parent.recv()
            proc.join()
            p50, p99, p999, top = np.percentile(r["late_us"], [50, 99, 99.9, 100])
            pin = "none" if cpu is None else f"CPU {cpu}"
            rows.append([f"{period * 1000:g}", pin, f"{p50:.0f}", f"{p99:.0f}", f"{p999:.0f}", f"{top:.0f}"])
    return rows


def run(quick: bool = False, soak: float | None = None) -> list[dict]:
    seconds = soak if soak is not None else (5.0 if quick else 60.0)
    motion = _motion_dict()
    rows = []
    warnings: set[str] = set()
    for period in PERIODS:
        for loaded in (False, True):
            for method in METHODS:
                r = _run_one(period, method, loaded, seconds, motion)
                warnings.update(r["warnings"])
                rows.append(_row(period, loaded, method, r))
    sched = "; ".join(sorted(warnings)) or f"SCHED_FIFO granted (priority 50), {os.cpu_count()} CPUs"
    note = (
        f"{seconds:g} s per row, one fresh generator process each (spawn), in-process simulated controller, "
        f"a goal put every ~100 ms over Zenoh on loopback. Lateness in us (wake-up minus deadline; goal: "
        f"p99.9 <= 300 us, 0 missed), compute per cycle in us (goal: p99 <= 100 us), put -> first changed "
        f"command in ms (goal: p99 <= one cycle + 1 ms). Load: the shipped recording tracked again and again "
        f"in another process (dmpd.vision.track_recording: PNG decode, tracker on both cameras, stereo), as "
        f"the daemon does while teaching. Scheduling: {sched}; load average "
        f"{os.getloadavg()[0]:.2f} when the report was written."
    )
    back_to_back = _compute_back_to_back(motion, 1000 if quick else 5000)
    floor = _floor_rows(3.0 if quick else 20.0)
    record_ab = _record_ab(motion, quick)
    return [
        {
            "title": "Machine floor: the generator's wait around an empty loop",
            "note": "SCHED_FIFO 50, clock_nanosleep to 100 us before the deadline then spin, no work, "
            "no load; lateness in us. What no loop on this machine can beat: the tails of the rows below are "
            "measured against it.",
            "columns": ["cycle ms", "pinned", "late p50", "late p99", "late p99.9", "late max"],
            "rows": floor,
        },
        {
            "title": "Generator compute per cycle, back to back",
            "note": "In-process, virtual clock (no sleeping between cycles), the loop built as the generator "
            "process builds it (a Zenoh session on loopback for the inputs and the state, the pipe to the"
            " daemon, no record of the commands) and run as the process runs it: gc frozen and disabled "
            "around the timed cycles. The bench's slow motion, a goal put on the bus every 15 cycles "
            "(taken by the cycle's own poll), temporal coupling off and on; us. The whole cycle (without "
            "the controller's model or the wait for its reply) is timed by the loop in a run of its own, "
            "with the in-process simulated controller (warm: its reply is there at once) and with the UDP"
            " simulated controller in another process (the cycle blocks on each reply as with a robot, so"
            " it resumes with colder caches). Each part is timed in a second run (in-process controller),"
            ' summed per cycle over the cycles it ran in ("cycles"), so a periodic part\'s figures are '
            "those of the cycles that carry it. Parts nest: the goal put is within the bus inputs, the "
            "DMP steps within temporal coupling's advance, the look-ahead steps within its planning (which "
            "runs in the idle time after the cycle's compute is recorded: not in the whole cycle). The whole "
            "cycle is timed with the run record off and on (the cycle packs its record into the shared ring"
            " the daemon writes the run's MCAP file from), twice each in turn, in the same run. Budget: "
            "the whole cycle p99 <= 100 us warm. The gap to the compute columns of the timing table below"
            " is what sleeping between cycles on this shared machine costs (cold caches, frequency).",
            "columns": ["controller", "temporal coupling", "part", "cycles", "p50 us", "p99 us"],
            "rows": back_to_back,
        },
        record_ab,
        {
            "title": "Generator cycle timing",
            "note": note,
            "columns": [
                "cycle ms",
                "load",
                "wait",
                "late p50",
                "late p99",
                "late p99.9",
                "late max",
                "missed",
                "cycles",
                "compute p50",
                "compute p99",
                "put->cmd p50 ms",
                "put->cmd p99 ms",
                "puts seen",
            ],
            "rows": rows,
        },
    ]


if __name__ == "__main__":  # the run record's A/B alone: python -m bench.bench_generator record [--quick]
    import sys

    if "record" not in sys.argv[1:]:
        raise SystemExit("usage: python -m bench.bench_generator record [--quick]")
    sec = _record_ab(_motion_dict(), quick="--quick" in sys.argv)
    print(sec["title"])
    print(sec["note"])
    for row in [sec["columns"], *sec["rows"]]:
        print(" | ".join(str(c) for c in row))
