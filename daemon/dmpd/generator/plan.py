"""A play plan, validated again in the generator (the daemon validated it first; the pipe is a boundary)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dmpd.bus.payloads import PayloadError, check_in_workspace, parse_goal, parse_point, parse_tau
from dmpd.config import Config
from dmpd.motion import Motion, check_playable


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
