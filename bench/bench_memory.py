"""Generator memory per play: the resident size after 10, 100 and 1000 plays.

Each row is a fresh process (multiprocessing "spawn", as the daemon starts the generator) running
``GeneratorLoop`` with the in-process simulated controller set up as the generator process sets it up, on the
virtual clock (the same work per cycle, without waiting for the deadlines, so 1000 plays take seconds). A play
is a 0.3 s motion between two goals, run to its end (IDLE), with a play message as the daemon sends it (the
motion as a dict, validated again in the generator). Resident size (VmRSS) after a full garbage collection.

The row "with the command record" keeps the simulated controller's record of every command received, the
growth the generator had before (tens of bytes per cycle, a few KB per play).
"""

from __future__ import annotations

import multiprocessing
from typing import Any

import numpy as np

CHECKPOINTS = (10, 100, 1000)


def _rss_kib() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def _child(record: bool, plays: tuple[int, ...], conn: Any) -> None:
    import gc

    from dmpd.config import Config
    from dmpd.generator import GeneratorLoop, Mode, VirtualClock, make_backend_for
    from dmpd.learn import Demonstration, learn
    from dmpd.testing.synthetic import minimum_jerk

    cfg = Config()
    a, b = [0.32, -0.10, 0.30], [0.38, 0.02, 0.33]
    t = np.linspace(0.0, 0.3, 60)
    u = t / 0.3
    x = np.array(a) + np.outer(minimum_jerk(u), np.subtract(b, a))
    motion = learn(Demonstration(t, x), "mem", n_bases=10).to_dict()
    backend = make_backend_for(cfg)
    backend.controller.record = record
    loop = GeneratorLoop(cfg, backend, None, VirtualClock(), on_message=lambda m: None)
    loop.open()
    out = {}
    cycles = 0
    for i in range(1, max(plays) + 1):
        ok = loop.play({"op": "play", "run_id": f"r{i}", "motion": motion, "goal": b if i % 2 else a})
        assert ok
        loop.cycle()
        while loop.mode != Mode.IDLE:
            loop.cycle()
            cycles += 1
        if i in plays:
            gc.collect()
            out[i] = (_rss_kib(), cycles)
    loop.finish()
    conn.send(out)


def _measure(record: bool) -> dict[int, tuple[int, int]]:
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe()
    p = ctx.Process(target=_child, args=(record, CHECKPOINTS, child))
    p.start()
    result = parent.recv()
    p.join()
    return result


def run(quick: bool = False) -> list[dict]:
    rows = []
    for record, label in ((False, "generator (as the daemon runs it)"), (True, "with the command record")):
        r = _measure(record)
        first, last = r[CHECKPOINTS[0]], r[CHECKPOINTS[-1]]
        plays = CHECKPOINTS[-1] - CHECKPOINTS[0]
        growth = last[0] - first[0]
        rows.append(
            [
                label,
                *(f"{r[n][0] / 1024:.1f}" for n in CHECKPOINTS),
                f"{growth / 1024:+.2f}",
                f"{1024 * growth / plays / 1024:.2f}",
                f"{(last[1] - first[1]) / plays:.0f}",
            ]
        )
    return [
        {
            "title": "Generator memory per play",
            "note": __doc__.split("\n\n")[1].replace("\n", " ")
            + " Requirement: after 1000 plays within 1 MB of after 10.",
            "columns": [
                "loop",
                "RSS after 10 plays MB",
                "after 100 MB",
                "after 1000 MB",
                "1000 - 10 MB",
                "KB per play",
                "cycles per play",
            ],
            "rows": rows,
        }
    ]


if __name__ == "__main__":
    for sec in run():
        print(sec["title"])
        print(" | ".join(sec["columns"]))
        for row in sec["rows"]:
            print(" | ".join(str(c) for c in row))
