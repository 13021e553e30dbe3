"""A play plan, validated again in the generator (the daemon validated it first; the pipe is a boundary);
the integrators a play of it runs; and its duration, known before it plays (:func:`planned_duration`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dmpd.bus.payloads import PayloadError, check_in_workspace, parse_goal, parse_point, parse_tau
from dmpd.config import Config
from dmpd.dmp import Integrator
from dmpd.dmp.temporal import TemporalCoupling, nominal_step
from dmpd.motion import Motion, check_playable

SCOUT_HORIZON = 4.0
"""Nominal seconds of look-ahead temporal coupling may compute, in taus (plus 2 s)."""
LANDING_SPEED = 0.05
"""The play's duration ends where the command speed falls below this fraction of its peak for good: where
the landing rule's 5 % point is (docs/generator.md, "The landing"); the landing after it takes ~0.1 s."""
LANDING_PROGRESS = 0.9
"""... once the phase is this far (a slow stretch before it is not the end)."""


@dataclass
class Plan:
    """A validated play plan (see docs/ARCHITECTURE.md, "Generator process")."""

    run_id: str
    motion: Motion
    goal: np.ndarray | None
    tau: float | None
    start: np.ndarray | None
    queue: bool


def parse_plan(msg: dict[str, Any], config: Config) -> Plan:
    """Validate a play message again in the generator; PayloadError (key ``plan``) naming the field."""
    key = "plan"
    run_id = msg.get("run_id", "")
    if not isinstance(run_id, str):
        raise PayloadError(key, "run_id", f"expected a string, got {type(run_id).__name__}")
    try:
        motion = check_playable(Motion.from_dict(msg["motion"]))  # the one validation of a motion
    except KeyError:
        raise PayloadError(key, "motion", "missing") from None
    except (TypeError, ValueError) as e:
        raise PayloadError(key, "motion", str(e)) from None
    ws = config.workspace
    goal = None if msg.get("goal") is None else parse_goal(key, msg["goal"], ws)
    tau = None if msg.get("tau") is None else parse_tau(key, msg["tau"])
    start = msg.get("start")
    if start is None or start == "current":
        start_arr = None
    else:
        start_arr = check_in_workspace(key, "start", parse_point(key, "start", start), ws)
    queue = msg.get("queue", False)
    if not isinstance(queue, bool):
        raise PayloadError(key, "queue", f"expected true or false, got {queue!r}")
    return Plan(run_id, motion, goal, tau, start_arr, queue)


def play_tau(plan: Plan) -> float:
    """The requested duration of a play of ``plan`` (s): its own tau, else the motion's."""
    return plan.tau if plan.tau is not None else float(plan.motion.tau)


def play_integrator(plan: Plan, config: Config, dt: float) -> Integrator:
    """An integrator of the play of ``plan`` at cycle ``dt`` (not started). With temporal coupling the DMP
    is stepped in its own (nominal) time, finely enough for a short tau (:func:`nominal_step`)."""
    gen = config.generator
    tau = play_tau(plan)
    step = nominal_step(dt, tau) if gen.temporal_coupling else dt
    return Integrator(
        plan.motion,
        step,
        goal_rate=tau / gen.goal_filter,
        a_e=gen.phase_stop_gain,
        position_tolerance=gen.settle_tolerance,
    )


def play_coupling(plan: Plan, config: Config, integ: Integrator, dt: float) -> TemporalCoupling:
    """Temporal coupling of ``integ`` within the configured limits, with its own look-ahead integrator."""
    lim = config.limits
    horizon = SCOUT_HORIZON * play_tau(plan) + 2.0
    scout = play_integrator(plan, config, dt)
    return TemporalCoupling(integ, scout, lim.velocity, lim.acceleration, lim.jerk, horizon)


def planned_duration(plan: Plan, config: Config, x0: Sequence[float] | None = None) -> float:
    """Seconds a play of ``plan`` takes from the start of its DMP (at rest at ``x0``: the plan's start, else
    the motion's own) to its landing point, where the command speed falls below ``LANDING_SPEED`` of its
    peak for good (the landing onto the goal takes ~0.1 s more; an approach to the start is not counted).

    A dry run of the play's own time scaling: the same integrator and temporal coupling (its planning done
    as the idle time would, the limiter taken as passing the DMP through, which it does in all but ~1 % of
    the cycles), or without coupling the DMP at its tau. No goal, tau or obstacle put is foreseen. Costs
    ~30 us a cycle of the play (tens of milliseconds for a few seconds): for the daemon, not for the cycle.
    """
    dt = config.robot.cycle
    motion = plan.motion
    start = plan.start if x0 is None and plan.start is not None else (motion.x0 if x0 is None else x0)
    goal = plan.goal if plan.goal is not None else np.asarray(motion.g, dtype=float)
    tau = play_tau(plan)
    integ = play_integrator(plan, config, dt)
    integ.start(x0=list(start), goal=goal, tau=tau)
    coupling = play_coupling(plan, config, integ, dt) if config.generator.temporal_coupling else None
    if coupling is not None:
        coupling.begin(0.0)
    bound = round((SCOUT_HORIZON * tau + 2.0) / dt)
    peak = 0.0
    for k in range(bound):
        if coupling is not None:
            coupling.plan_ahead(_always)
            coupling.advance(dt)
            v = coupling.v
        else:
            integ.step(0.0, dt)
            v = integ.xd
        speed = math.sqrt(float(v[0]) ** 2 + float(v[1]) ** 2 + float(v[2]) ** 2)
        if speed > peak:
            peak = speed
        elif integ.progress >= LANDING_PROGRESS and speed < LANDING_SPEED * peak:
            return (k + 1) * dt
    return bound * dt


def _always() -> bool:
    return True
