"""A cell: goal put to first changed command through the cell's router vs directly to the daemon, same run.

A router process (``python -m dmpd.bus.router`` with the shipped config/cell/router.json5: user/password and
access control), the daemon's session in this process (a peer on loopback connected to the router as arm1,
as config/cell/arm1.yaml has it) and a generator process (spawn) with the in-process simulated controller,
connected to the daemon with the arm's login. Two programs put goals, alternately, every ~100 ms (random
phase): one connected to the daemon's own endpoint (a program on the robot PC, as on a single PC), one to the
router as the operator (a program elsewhere in the cell). Each put carries its CLOCK_MONOTONIC time as
attachment; the generator records the time to the first command sent after the goal was applied. The goals
of the two programs differ, which tells the paths apart.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import random
import secrets
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.bench_generator import _free_endpoint, _motion_dict

ROOT = Path(__file__).resolve().parents[1]
PREFIX = "cell1/arm1/dmp"
PATHS = {
    "direct (client -> daemon -> generator)": ([0.40, 0.10, 0.40], [0.33, -0.10, 0.32]),
    "router (client -> router -> daemon -> generator)": ([0.41, 0.12, 0.39], [0.34, -0.12, 0.33]),
}


def _child(zcfg: Any, endpoint: str, seconds: float, motion: dict, conn: Any) -> None:
    import zenoh

    from dmpd.bus.session import generator_config
    from dmpd.config import Config, RobotConfig, WorkspaceConfig
    from dmpd.generator import GeneratorLoop, make_backend_for
    from dmpd.generator.stats import CycleStats
    from dmpd.generator.timing import RealClock, configure_realtime

    cfg = dataclasses.replace(
        Config(),
        zenoh=zcfg,
        robot=RobotConfig(cycle=0.0071),
        workspace=WorkspaceConfig(min=(0.30, -0.22, 0.25), max=(0.47, 0.22, 0.52)),
    )
    configure_realtime(cfg.generator.priority, cfg.generator.cpu)
    session = zenoh.open(generator_config(zcfg, [endpoint]))
    n = int(seconds / cfg.robot.cycle) + 1000
    loop = GeneratorLoop(cfg, make_backend_for(cfg), session, RealClock(), keep=n)
    loop.open()
    applied: list[list[float]] = []
    apply_put = loop.apply_put

    def recording(name: str, payload: bytes) -> bool:  # which goal each recorded latency belongs to
        ok = apply_put(name, payload)
        if ok and name == "goal":
            applied.append(json.loads(payload))
        return ok

    loop.apply_put = recording  # type: ignore[method-assign]
    loop.play({"op": "play", "run_id": "bench", "motion": motion, "start": [0.33, -0.1, 0.32], "tau": 1e3})
    while loop.mode.value != "PLAYING":
        loop.cycle()
    conn.send("playing")
    while not conn.poll():  # the parent checks both paths reach the generator, then says go
        loop.cycle()
    conn.recv()
    loop.stats = CycleStats(keep=n)
    applied.clear()
    end = time.monotonic_ns() + int(seconds * 1e9)
    while time.monotonic_ns() < end and not conn.poll():
        loop.cycle()
    conn.send({"put": list(loop.stats.put_latency), "goals": applied, "cycles": loop.stats.cycles})
    loop.finish()
    loop.close()
    session.close()


def _router(tmp: Path, endpoint: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dmpd.bus.router",
            "--config",
            str(ROOT / "config" / "cell" / "router.json5"),
            "--listen",
            endpoint,
            "--set",
            f'transport/auth/usrpwd/dictionary_file="{tmp / "users.txt"}"',
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    line = proc.stdout.readline()  # type: ignore[union-attr]
    if not line.startswith("router ready"):
        raise RuntimeError(f"the router did not start: {line}")
    return proc


def _measure(seconds: float) -> dict[str, Any]:
    import zenoh

    from dmpd.bus.session import Credentials, client_config, daemon_config
    from dmpd.config import ZenohConfig

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        pw = {n: secrets.token_urlsafe(12) for n in ("arm1", "operator")}
        (tmp / "users.txt").write_text("".join(f"{n}:{p}\n" for n, p in pw.items()))
        (tmp / "arm1-users.txt").write_text(f"arm1:{pw['arm1']}\n")
        router_ep, daemon_ep = _free_endpoint(), _free_endpoint()
        router = _router(tmp, router_ep)
        zcfg = ZenohConfig(
            prefix=PREFIX,
            listen=(daemon_ep,),
            connect=(router_ep,),
            user="arm1",
            users_file=str(tmp / "arm1-users.txt"),
        )
        daemon = zenoh.open(daemon_config(zcfg))
        sessions = {
            "direct": zenoh.open(client_config((daemon_ep,), credentials=Credentials("arm1", pw["arm1"]))),
            "router": zenoh.open(
                client_config((router_ep,), credentials=Credentials("operator", pw["operator"]))
            ),
        }
        ctx = multiprocessing.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_child, args=(zcfg, daemon_ep, seconds, _motion_dict(), child))
        proc.start()
        try:
            if not parent.poll(60):
                raise RuntimeError("the generator did not start")
            parent.recv()
            pubs = [s.declare_publisher(f"{PREFIX}/goal") for s in sessions.values()]
            _both_paths_reach(sessions["router"], pubs)
            parent.send("go")
            rnd = random.Random(1)
            goals = list(PATHS.values())
            end, k = time.monotonic() + seconds - 0.3, 0
            while time.monotonic() < end:
                time.sleep(0.08 + 0.04 * rnd.random())
                path = k % 2
                stamp = time.monotonic_ns().to_bytes(8, "little")
                pubs[path].put(json.dumps(goals[path][(k // 2) % 2]), attachment=stamp)
                k += 1
            if not parent.poll(seconds + 30):
                raise RuntimeError("the generator did not report")
            result = parent.recv()
            proc.join(10)
        finally:
            if proc.is_alive():
                proc.terminate()
            for s in sessions.values():
                s.close()
            daemon.close()
            router.terminate()
            router.wait(10)
    result["puts"] = k
    return result


def _both_paths_reach(observer: Any, pubs: list[Any]) -> None:
    """Put on each path until the generator's state shows that path's goal (routes are declared)."""
    import queue

    q: queue.Queue[Any] = queue.Queue()
    sub = observer.declare_subscriber(f"{PREFIX}/state", lambda s: q.put(json.loads(s.payload.to_bytes())))
    try:
        for pub, (goal, _) in zip(pubs, PATHS.values(), strict=True):
            deadline = time.monotonic() + 30
            while True:
                if time.monotonic() > deadline:
                    raise RuntimeError("a path does not reach the generator")
                pub.put(json.dumps(goal))
                try:
                    st = q.get(timeout=0.5)
                except queue.Empty:
                    continue
                if st.get("goal") and np.allclose(st["goal"], goal):
                    break
    finally:
        sub.undeclare()


def run(quick: bool = False) -> list[dict]:
    seconds = 10.0 if quick else 60.0
    r = _measure(seconds)
    n = min(len(r["put"]), len(r["goals"]))
    lat = np.array(r["put"][:n]) / 1e6
    rows = []
    for name, goals in PATHS.items():
        mine = np.array([any(np.allclose(g, x) for x in goals) for g in r["goals"][:n]], dtype=bool)
        v = lat[mine]
        p = np.percentile(v, (50, 99)) if v.size else (np.nan, np.nan)
        rows.append([name, v.size, f"{p[0]:.2f}", f"{p[1]:.2f}", f"{v.max():.2f}" if v.size else "-"])
    return [
        {
            "title": "Cell: goal put to first changed command, through the router vs direct",
            "note": f"{seconds:g} s, {r['puts']} puts alternating between the two paths (~100 ms apart), "
            f"{n} recorded by the generator; 7.1 ms cycle, in-process simulated controller; router and "
            "daemon with user/password authentication, the router with the shipped access control. All on "
            "loopback on this machine, so the router adds its processing, not a network. Latency in ms "
            "(it includes the wait for the next cycle, up to 7.1 ms).",
            "columns": ["path", "puts", "p50 ms", "p99 ms", "max ms"],
            "rows": rows,
        }
    ]


if __name__ == "__main__":
    for sec in run(quick="--quick" in sys.argv):
        print(sec["title"])
        print(sec["note"])
        for row in [sec["columns"], *sec["rows"]]:
            print(" | ".join(str(c) for c in row))
