"""Plan vs play: does the dry run (``dmpctl play --dry-run``) tell how long the play takes?

Over the cases of ``bench_played`` (its arcs at 0.8x-4x the velocity limit and its loops over the
acceleration limit; here learned from the timed path itself, not from a rendered recording: the question is
the plan, not the teach), each as taught, with a tau given (0.7 of the taught one) and with a goal given
(5 cm aside): the dry run (``dmpd.generator.dryrun``, from the simulator's home joints, the approach to the
motion's start included) against the real play of the same plan by the generator loop through the UDP
simulated controller (``SimServer``, MXT over loopback, in a thread, answering each packet at once: the
virtual clock sets the pace) on the virtual clock, from the same pose, until its run is finished. The goal:
the plan's duration within 2 % of the play's.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from bench.bench_played import CASES, REST, WS, _timed
from dmpd.config import Config, RobotConfig
from dmpd.generator import GeneratorLoop, Mode, VirtualClock
from dmpd.generator.dryrun import dry_run
from dmpd.learn import Demonstration, learn
from dmpd.robot import MelfaDriver
from dmpd.robot.simserver import SimServer


def _motion(shape, ratio: float, kind: str, limits, name: str):
    peak = ratio * (limits.velocity[0] if kind == "v" else limits.acceleration[0])
    path, move = _timed(shape, peak, kind)
    t = np.linspace(0.0, 2 * REST + move, 240)
    return learn(Demonstration(t, path(t)), name)


def _played(cfg: Config, plan: dict) -> tuple[float, str | None]:
    """Seconds from the hand-over to the run's end, played through the UDP simulated controller."""
    # the virtual clock sets the pace: the controller follows it packet by packet (as the tests' UDP rig)
    server = SimServer(
        port=0, cycle=cfg.robot.cycle, reply="immediate", timeout_cycles=-1, late_tolerance=50.0
    )
    with server:
        config = dataclasses.replace(cfg, robot=RobotConfig(backend="melfa", port=server.port))
        driver = MelfaDriver("127.0.0.1", server.port, cycle=config.robot.cycle, lost_after=1.0)
        out: list[dict] = []
        loop = GeneratorLoop(config, driver, None, VirtualClock(), on_message=out.append)
        loop.open()
        try:
            assert loop.play({"op": "play", "run_id": "b", **plan})
            for n in range(1, 40000):
                loop.cycle()
                if loop.mode == Mode.FAULT:
                    return n * config.robot.cycle, loop.fault
                if any(m["op"] == "finished" for m in out):
                    return n * config.robot.cycle, None
            return float("nan"), "not finished"
        finally:
            loop.finish()
            driver.close()
            loop.close()


def run(quick: bool = False) -> list[dict]:
    cfg = dataclasses.replace(Config(), workspace=WS)
    limits = cfg.limits
    rows, errors = [], []
    cases = CASES[1:4:2] if quick else CASES
    for k, (name, shape, ratio, kind) in enumerate(cases):
        motion = _motion(shape, ratio, kind, limits, f"case{k}")
        aside = np.clip(np.add(motion.g, (0.0, 0.05, 0.0)), WS.min, WS.max).tolist()
        variants = [
            ("as taught", {}),
            ("tau x0.7", {"tau": 0.7 * motion.tau}),
            ("goal 5 cm aside", {"goal": aside}),
        ]
        for label, extra in variants:
            plan = {"motion": motion.to_dict(), "start": list(motion.x0), **extra}
            t0 = time.perf_counter()
            report = dry_run(cfg, plan, None)
            computed = time.perf_counter() - t0
            played, fault = _played(cfg, plan)
            error = report["duration_s"] / played - 1.0
            errors.append(abs(error))
            rows.append(
                [
                    name,
                    label,
                    "yes" if report["feasible"] else f"no: {report['reason']}",
                    f"{report['duration_s']:.3f}",
                    f"{played:.3f}" + (f" (FAULT: {fault})" if fault else ""),
                    f"{100 * error:+.2f} %",
                    f"{report['time_scale']['min']:.2f}",
                    f"{computed:.2f}",
                ]
            )
    return [
        {
            "title": "Plan vs play: the dry run's duration against the play's",
            "note": __doc__.split("\n\n", 1)[1].strip()
            + f"\n\nWorst error {100 * max(errors):.2f} % over {len(errors)} plays (goal <= 2 %).",
            "columns": [
                "case",
                "plan",
                "feasible",
                "dry run, s",
                "played, s",
                "error",
                "lowest time scale",
                "dry run computed in, s",
            ],
            "rows": rows,
        }
    ]
