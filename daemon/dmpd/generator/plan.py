"""A play plan, validated again in the generator (the daemon validated it first; the pipe is a boundary);
and the integrators a play of it runs (its duration, known before it plays, is the dry run's:
:mod:`dmpd.generator.dryrun`).
"""

from __future__ import annotations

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


@dataclass
class Plan:
    """A validated play plan (see docs/ARCHITECTURE.md, "Generator process")."""

    run_id: str
    motion: Motion
    goal: np.ndarray | None
    tau: float | None
    start: np.ndarray | None
    queue: bool
    replace: bool = False
    """Stop a run that is playing smoothly, then play this one (without it, or ``queue``, such a play is
    refused)."""
    by: str = ""
    """Who asked, as the requester named itself (for the refusal, the reply and the replaced run's end)."""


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
    replace = msg.get("replace", False)
    if not isinstance(replace, bool):
        raise PayloadError(key, "replace", f"expected true or false, got {replace!r}")
    if replace and queue:
        raise PayloadError(key, "replace", "give replace or queue, not both")
    by = msg.get("by") or ""
    if not isinstance(by, str):
        raise PayloadError(key, "by", f"expected a string, got {type(by).__name__}")
    return Plan(run_id, motion, goal, tau, start_arr, queue, replace, by)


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
