"""The telemetry: what the generator tells the daemon (the pipe) and the bus (``state``, ``events``).

``state`` goes out every ``round(1 / (state_rate dt))`` cycles, a status to the daemon a few times a second
and on every mode change, the statistics summary once a second; the periodic work is spread over cycles (the
status and the summary each on a cycle of their own, see ``_publish_periodic``). Every message to the daemon
goes through ``_emit``, every event through ``publish_event``.

May touch: its own state (below) and the pipe (``conn``: it is dropped, and a shutdown requested, when the
daemon is gone); everything else it only reads (the mode, the play, the limiter, the arm's health).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from typing import Any

from dmpd.bus.payloads import event
from dmpd.generator import messages
from dmpd.generator.modes import Mode
from dmpd.generator.plan import Plan

log = logging.getLogger("dmpd.generator")

STATUS_PERIOD = 0.25
"""Seconds between status messages to the daemon."""
STATS_PERIOD = 1.0
"""Seconds between cycle-statistics summaries (percentiles of the last cycles: ~50 us, kept rare)."""


class Telemetry:
    """The telemetry, a part of :class:`dmpd.generator.loop.GeneratorLoop` (its state is the loop's)."""

    def _init_telemetry(self, session: Any, on_message: Callable[[dict[str, Any]], None] | None) -> None:
        self.on_message = on_message
        dt = self.dt
        self._state_every = max(1, round(1.0 / (self.config.generator.state_rate * dt)))
        self._status_every = max(1, round(STATUS_PERIOD / dt))
        self._stats_every = max(1, round(STATS_PERIOD / dt))
        self._summary: dict[str, float | int] = {}
        self._stats_due = False  # the summary / the status is due and waits for a cycle without state
        self._status_due = False
        self._events_due: list[tuple[str, str, dict[str, Any]]] = []  # debug events for a cycle of their own
        self._last_plan: Plan | None = None  # the run a mode change is about, once it ended
        self._last_goal: list[float] | None = None  # ... and its goal in force when it ended
        self._pub_state = self._pub_events = None
        if session is not None:
            self._pub_state = session.declare_publisher(self.keys.state)
            self._pub_events = session.declare_publisher(self.keys.events)

    def _close_telemetry(self) -> None:
        for pub in (self._pub_state, self._pub_events):
            if pub is not None:
                pub.undeclare()
        self._pub_state = self._pub_events = None

    def _publish_periodic(self, index: int) -> None:
        """The periodic work of cycle ``index``: ``state`` keeps its cycles, the statistics summary, the
        status and a deferred event (:meth:`defer_event`) each run on the first cycle at or after theirs that
        publishes no state and runs no other of them (at once when every cycle publishes state), so no cycle
        carries two of them."""
        state_every = self._state_every
        busy = index % state_every == 0
        if busy:
            self._publish_state()
        if index % self._stats_every == 0:
            self._stats_due = True
        if index % self._status_every == 0:
            self._status_due = True
        if not busy or state_every == 1:
            if self._stats_due:
                self._stats_due = False
                self._summary = self.stats.summary()
                busy = state_every > 1
            if self._status_due and not busy:
                self._status_due = False
                self._emit_status()
                busy = state_every > 1
            if self._events_due and not busy:
                level, message, extra = self._events_due.pop(0)
                self.publish_event(level, message, **extra)

    def defer_event(self, level: str, message: str, **extra: Any) -> None:
        """An event that may wait a few cycles (a debug note): published by ``_publish_periodic`` on a cycle
        of its own, not on the cycle that had the news (an event costs a JSON encoding and a Zenoh put, as
        much again as a goal put's own work)."""
        self._events_due.append((level, message, extra))

    def _report_mode(self, old: Mode, why: str) -> None:
        """A mode change (``old`` -> ``self.mode``): an event naming the run it is about, and a status."""
        mode = self.mode
        plan = self.plan if self.plan is not None else self._last_plan
        self._last_plan = plan
        context = None  # what the line is about (a mode change only, not per cycle)
        if plan is not None:  # the goal in force (after a retarget the new one), not the play's first
            shown = self._goal_shown() if plan is self.plan else self._last_goal
            goal = None if shown is None else [round(float(v), 4) for v in shown]
            context = {"run_id": plan.run_id, "motion": plan.motion.name, "goal": goal}
        text = f"mode {old.value} -> {mode.value}" + (f": {why}" if why else "")
        if context is not None:
            text += f" (motion {context['motion']}, run {context['run_id']}, goal {context['goal']})"
        self.publish_event("info", text, context=context)
        self._emit_status()

    def status(self) -> dict[str, Any]:
        """The fields of the :class:`messages.Status` the daemon is sent (and reports on ``status``)."""
        integ, plan = self.integ, self.plan
        return {
            "mode": self.mode.value,
            "run_id": plan.run_id if plan is not None else None,
            "motion": plan.motion.name if plan is not None else None,
            "progress": integ.progress if integ is not None else None,
            "x": list(self.limiter.position),
            "goal": self._goal_shown(),
            "pending_goal": self.bus_goal.tolist() if self.bus_goal is not None else None,
            "tau": self._tau() if integ is not None else None,
            **self._time_scaling(),
            "link": not self.backend.link_lost and self.mode != Mode.FAULT,
            "fault": self.fault,
            "arm": self._arm_status(),
            "stats": self._summary,
            "s": integ.s if integ is not None else None,
            "limited": self.limiter.limited,
            "pose": self.robot.feedback_pose.tolist() if self.robot is not None else None,
            "obstacles": self.obstacles.tolist(),
        }

    def _goal_shown(self) -> list[float] | None:
        """The goal of the run (the filter's target), else the approach's, else a goal put while idle that
        the next play without a goal will take."""
        if self.integ is not None:
            return self.integ.goal_target.tolist()
        if self.plan is not None and self.plan.goal is not None:
            return self.plan.goal.tolist()
        return self.bus_goal.tolist() if self.bus_goal is not None else None

    def _emit_status(self) -> None:
        self._emit(messages.Status(self.status()))

    def _emit(self, msg: messages.Message | dict[str, Any]) -> None:
        """Send one message of the protocol to the daemon, as its wire dict (never blocking: in the generator
        process ``conn`` is a :class:`dmpd.generator.pipe.DaemonPipe`). A dict (the form a few callers
        still build) is turned into its typed message first: one outside the protocol raises
        :class:`messages.UnknownMessage` here, in the generator, instead of being refused by the daemon."""
        typed = msg if isinstance(msg, messages.Message) else messages.from_wire(msg)
        wire = typed.to_wire()
        if isinstance(typed, messages.Finished):  # the goal in force at the end (integ still runs here)
            self._last_goal = self._goal_shown()
        if self.ring is not None and not isinstance(
            typed, messages.Status | messages.Ready
        ):  # ends, refusals
            self._record_event(
                event(
                    "info",
                    "generator",
                    f"message {typed.op}",
                    message_op=typed.op,
                    **{k: v for k, v in wire.items() if k != "op"},
                )
            )
        if self.on_message is not None:
            self.on_message(wire)
        if self.conn is not None:
            try:
                self.conn.send(wire)
            except (OSError, EOFError, BrokenPipeError):
                self.conn = None
                self.request_shutdown()

    def publish_event(self, level: str, message: str, **extra: Any) -> None:
        """An event on ``events`` (and in the run record): stamped with the time, and, while a run is on or
        just ended, its ``run_id`` and its current goal (the goal filter's target: after a retarget the new
        one), unless ``extra`` names them itself."""
        if level == "error":
            log.warning(message)
        elif level == "debug":
            log.debug(message)
        else:
            log.info(message)
        plan = self.plan if self.plan is not None else self._last_plan
        if plan is not None:
            extra.setdefault("run_id", plan.run_id)
            goal = self._goal_shown() if self.plan is not None else self._last_goal
            extra.setdefault("goal", None if goal is None else [round(float(v), 5) for v in goal])
        if self._pub_events is None and self.ring is None:
            return
        payload = event(level, "generator", message, **extra)
        if self._pub_events is not None:
            self._pub_events.put(payload)
        self._record_event(payload)

    def _publish_state(self) -> None:
        if self._pub_state is None:
            return
        integ, lim, plan = self.integ, self.limiter, self.plan
        robot = self.robot
        state = {
            "mode": self.mode.value,
            "motion": plan.motion.name if plan is not None else None,
            "run_id": plan.run_id if plan is not None else None,
            "s": integ.s if integ is not None else None,
            "progress": integ.progress if integ is not None else None,
            "x": self._dmp_x().tolist() if integ is not None else list(lim.position),
            "cmd": list(lim.position),
            "v": list(lim.velocity),
            "goal": self._goal_shown(),
            "tau": self._tau() if integ is not None else None,
            **self._time_scaling(),
            "limited": lim.limited,
            "pose": robot.feedback_pose.tolist() if robot is not None else None,
            "joints": robot.joints.tolist() if robot is not None else None,
            "tcount": robot.tcount if robot is not None else None,
            "divergence": self.feedback.divergence,
            "fault": self.fault,
            "obstacles": self.obstacles.tolist(),
            "t": self.clock.now_ns() / 1e9,
            "stats": self._summary,
        }
        self._pub_state.put(json.dumps(state).encode())
