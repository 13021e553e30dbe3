"""The play: a plan started (or queued), its DMP stepped each cycle through the limiter, landed and settled.

In PLAYING/SETTLING the DMP is advanced by the elapsed time (with temporal coupling, :mod:`dmpd.dmp.temporal`,
its own time by r times that, r in (0, 1] keeping its path within the limits), slowed by the phase stopping
error ``e`` of the previous cycle (``self.tracking_error``, the arm's health computes it), then the limiter
follows it; near the end the landing (a ruckig move onto the goal, see ``_land``). A queued plan starts when
the running motion's phase is ``HANDOVER_PROGRESS`` done, from the commanded position and velocity, so the
arm does not stop between motions.

One run at a time: a play while a run approaches, plays or settles (or waits to replace one) is refused,
naming that run, unless it is queued (``queue``: one queued plan at most) or ``replace``: the running run
ends as stopped (``replaced_by`` the new run, ``by`` whoever asked), the arm comes to rest by the same
jerk-limited stop as a stop put, and the new plan begins from rest (``replacing``).

May touch: its own state (below), the limiter, the mode (through the loop's ``_set_mode``), the arm's health
(``tracking_error``, ``_tracking_error``, ``_arm_arrived``, the last reply) and the telemetry's ``_emit`` /
``publish_event``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dmpd.bus.payloads import PayloadError
from dmpd.dmp import Integrator
from dmpd.dmp.temporal import TemporalCoupling
from dmpd.generator import messages
from dmpd.generator.modes import Mode
from dmpd.generator.plan import Plan, parse_plan, play_coupling, play_integrator, play_tau
from dmpd.generator.vec3 import norm3

REST_VELOCITY = 1e-3
"""Command speed (m/s) below which SETTLING counts the arm at rest."""
HANDOVER_PROGRESS = 0.9
"""Phase progress of the running motion at which a queued one takes over (thesis 2.7: before it ends, so the
arm blends into the next motion instead of stopping at the first goal)."""
LAND_PROGRESS = 0.9
"""Phase progress from which the landing may begin."""
LAND_SPEED = 0.049
"""The landing begins when the command speed has fallen below this fraction of the play's peak: just after
the 5 % point of the landing rule (from there the speed never exceeds 5 % of the peak again and the command
is at rest on the goal within 0.5 s), while the DMP is still braking, not creeping."""
LAND_SPEED_CAP = 0.048
"""The landing's per-axis velocity bounds have a Euclidean norm of at most this fraction of the peak."""
LAND_REACH = 0.4
"""s: a slow command (below LAND_SPEED) this close to the goal in time at the landing's speed lands even
before LAND_PROGRESS (a time-scaled DMP may be slow well before its phase ends)."""
LAND_TIME_SCALE = 0.5
"""With temporal coupling, the landing waits while the DMP's time scale is below this ..."""
LAND_CHORD = 5e-4
"""... unless the goal is this close (m): the straight landing then stays this close to the path."""
LAND_ACCELERATION = 0.5
"""m/s^2: the landing brakes at most this hard per axis (or as hard as the command already does)."""
PLAN_RESERVE = 0.5
"""Share of the cycle before the next deadline in which no planning slice starts (a slice is ~0.2-0.4 ms)."""


class Player:
    """The play, a part of :class:`dmpd.generator.loop.GeneratorLoop` (its state is the loop's)."""

    integ: Integrator | None
    coupling: TemporalCoupling | None
    plan: Plan | None
    queued: Plan | None
    replacing: Plan | None

    def _init_play(self) -> None:
        self.integ = None
        self.coupling = None  # temporal coupling of the running play, if on
        self.plan = None  # the running (or approaching) plan
        self.queued = None
        self.replacing = None  # a plan that begins once the stop of the run it replaced is at rest
        self._landing = False  # the last stretch: a ruckig move onto the goal (see _play_cycle, _land)
        self._peak_speed = 0.0  # the running play's peak command speed (m/s), for the landing rule
        self._settle_since = 0  # cycle_index when SETTLING began (or a goal/tau put arrived in it)

    # -- commands ------------------------------------------------------------------------------------------
    def play(self, play: messages.Play | dict[str, Any]) -> bool:
        """Validate and start (or queue) a plan (a :class:`messages.Play`, or its plan as a dict); False with
        a :class:`messages.Rejected` when refused."""
        msg = play.plan if isinstance(play, messages.Play) else play
        run_id = msg.get("run_id") if isinstance(msg.get("run_id"), str) else ""
        late = play.overdue() if isinstance(play, messages.Play) else None
        if late is not None:  # the client stopped waiting for the answer: it must not move the arm now
            return self._reject(run_id, f"its deadline passed {late:.3f} s ago (the client gave up waiting)")
        if self.mode == Mode.FAULT:
            return self._reject(run_id, f"in FAULT ({self.fault}); acknowledge it first")
        try:
            plan = parse_plan(msg, self.config)
        except PayloadError as e:
            return self._reject(run_id, str(e))
        goal = self._goal_for(plan)
        if not self.limiter.inside(goal):
            return self._reject(run_id, f"goal {goal.tolist()} is outside the workspace box")
        if self.limiter.error is not None:
            if not self.limiter.at_rest:
                return self._reject(run_id, f"still stopping after a limiter error ({self.limiter.error})")
            self.limiter.reset(self.limiter.position)
        running = self.plan if self.mode in (Mode.APPROACH, Mode.PLAYING, Mode.SETTLING) else None
        waiting = running or self.replacing  # the run a new play would displace
        if plan.queue and waiting is not None:
            if self.queued is not None:
                return self._reject(
                    run_id, f"run {self.queued.run_id} ({self.queued.motion.name}) is already queued"
                )
            self.queued = plan
            self._emit(messages.Accepted(run_id, "queued", after=waiting.run_id, goal=goal.tolist()))
            return True
        if waiting is not None and not plan.replace:
            what = "waits to start" if running is None else f"is {self.mode.value}"
            asker = f", asked by {waiting.by}" if waiting.by else ""
            return self._reject(
                run_id,
                f"run {waiting.run_id} ({waiting.motion.name}{asker}) {what}; replace stops it smoothly and "
                "plays this one (dmpctl play --replace), queue plays this one after it (--queue)",
            )
        if waiting is not None:
            self.queued = None
            self._replace(plan, running)
            return True
        self.queued = None
        self._begin(plan)
        return True

    def _replace(self, plan: Plan, running: Plan | None) -> None:
        """``replace``: the run playing (or the plan waiting to replace one) ends as replaced by ``plan``; a
        moving arm stops smoothly and ``plan`` begins once it is at rest."""
        old = running if running is not None else self.replacing
        assert old is not None
        if running is not None:
            self._finished(stopped=True, replaced_by=plan.run_id, by=plan.by)
            self.limiter.stop()
            self._set_mode(Mode.STOPPING, f"replaced by run {plan.run_id}")
        else:  # never started: its end is said all the same (its requester waits for it)
            self._emit(messages.Finished(old.run_id, None, stopped=True, replaced_by=plan.run_id, by=plan.by))
        self.replacing = plan
        self._emit(
            messages.Accepted(
                plan.run_id, "after_stop", replaced=old.run_id, goal=self._goal_for(plan).tolist()
            )
        )

    def _goal_for(self, plan: Plan) -> np.ndarray:
        if plan.goal is not None:
            return plan.goal
        if self.bus_goal is not None:
            return self.bus_goal
        return np.asarray(plan.motion.g, dtype=float)

    def _begin(self, plan: Plan) -> None:
        """Start ``plan`` now: approach its start (or, from outside the box, the nearest point inside), else
        play from the commanded position and velocity (a moving arm is taken over, not stopped)."""
        plan.goal = self._goal_for(plan)
        self.bus_goal = None
        lim = self.limiter
        start = plan.start
        if start is None and not lim.inside(lim.position):
            ws = self.config.workspace
            start = np.clip(np.asarray(lim.position), ws.min, ws.max)
        self._finished(stopped=True)  # a plan still running is replaced
        self.plan = plan
        if start is not None:
            lim.approach(start)
            self._set_mode(Mode.APPROACH)
            return
        self._start_integrator(plan, lim.position, None if lim.at_rest else lim.velocity)

    def _start_integrator(self, plan: Plan, x0: list[float], v0: list[float] | None) -> None:
        integ = play_integrator(plan, self.config, self.dt)
        integ.start(x0=list(x0), v0=None if v0 is None else list(v0), goal=plan.goal, tau=play_tau(plan))
        if self.obstacles.shape[0]:
            integ.set_obstacles(self.obstacles)
        self.integ = integ
        self.coupling = None
        if self.config.generator.temporal_coupling:
            self.coupling = play_coupling(plan, self.config, integ, self.dt)
            self.coupling.begin(0.0 if v0 is None else 1.0)
        self.tracking_error = 0.0
        self._landing = False
        self._peak_speed = 0.0
        self._set_mode(Mode.PLAYING)

    def stop(self, why: str = "stop") -> None:
        """Jerk-limited stop then HOLD; drops the queued plan (and one waiting to replace a run: ended as
        stopped). Nothing to do at rest or in FAULT."""
        self.queued = None
        self._drop_replacing()
        if self.mode in (Mode.PLAYING, Mode.SETTLING, Mode.APPROACH):
            self._finished(stopped=True)
            self.limiter.stop()
            self._set_mode(Mode.STOPPING, why)

    def _drop_replacing(self, fault: str | None = None) -> None:
        """A plan waiting for a stop to begin does not begin: its end (stopped, or by ``fault``)."""
        waiting, self.replacing = self.replacing, None
        if waiting is not None:
            self._emit(messages.Finished(waiting.run_id, None, stopped=True, fault=fault))

    def _begin_replacing(self) -> bool:
        """Once the replaced run's stop is at rest: begin the plan that replaced it (False: there is none)."""
        plan, self.replacing = self.replacing, None
        if plan is None:
            return False
        self._begin(plan)
        return True

    def _reject(self, run_id: str, reason: str) -> bool:
        self._emit(messages.Rejected(run_id, reason))
        self.publish_event("error", f"play refused: {reason}", key="plan", run_id=run_id)
        return False

    def _finished(
        self, stopped: bool, fault: str | None = None, replaced_by: str | None = None, by: str | None = None
    ) -> None:
        """Report the end of the running plan (``stopped``: ended early; ``fault``: by that FAULT;
        ``replaced_by``: by that run's play, asked ``by``) and forget it. The final error is the arm's: its
        encoder pose against the goal."""
        plan, self.plan = self.plan, None
        if plan is None:
            return
        goal = self.integ.goal_target if self.integ is not None else plan.goal
        where = self.robot.feedback_pose if self.robot is not None else self.limiter.position
        final_error = norm3(where, goal) if goal is not None else None
        self._emit(
            messages.Finished(
                plan.run_id, final_error, stopped=stopped, fault=fault, replaced_by=replaced_by, by=by or None
            )
        )

    # -- the cycle -----------------------------------------------------------------------------------------
    def _play_cycle(self, mode: Mode, elapsed: float) -> list[float]:
        """PLAYING / SETTLING: one DMP step (through temporal coupling when it is on), the limiter, then the
        hand-over to a queued plan, the landing and the end of the run."""
        lim, integ = self.limiter, self.integ
        assert integ is not None
        if self._landing:
            self._step_dmp(elapsed, 0.0)  # the DMP goes on, so that a new goal is followed from its state
            cmd = lim.step()
        else:
            x, v, a = self._step_dmp(elapsed, self.tracking_error)
            cmd = lim.follow(x, v, a)
            self.tracking_error = self._tracking_error(cmd, x)
        vel = lim.velocity
        speed = math.sqrt(vel[0] * vel[0] + vel[1] * vel[1] + vel[2] * vel[2])
        if speed > self._peak_speed:
            self._peak_speed = speed
        progress = integ.progress
        if lim.error is not None:
            self.publish_event("error", f"limiter: {lim.error}; stopping")
            self._set_mode(Mode.STOPPING)
        elif self.queued is not None and progress >= HANDOVER_PROGRESS:
            queued, self.queued = self.queued, None
            self._finished(stopped=False)  # handed over, not stopped
            self._begin(queued)
        elif self._landing:
            if lim.at_rest and progress >= 1.0:
                # finished once the arm's encoders rest on the goal (else, in a bounded wait, FAULT)
                if self._arm_arrived(integ.goal_target):
                    self._finished(stopped=False)
                    self._set_mode(Mode.IDLE)
            elif mode == Mode.PLAYING and progress >= 1.0:
                self._enter_settling()
            elif mode == Mode.SETTLING:
                self._check_settle_time()
        else:
            if mode == Mode.PLAYING and progress >= 1.0:
                self._enter_settling()
            slow = speed <= LAND_SPEED * self._peak_speed
            dist = norm3(lim.position, integ.goal_target)
            near = dist <= LAND_REACH * LAND_SPEED_CAP * self._peak_speed
            # a DMP slowed by temporal coupling is slow on a stretch it would play fast: the straight landing
            # would cut that stretch, so it waits for the DMP's own slow end (or the last LAND_CHORD m)
            braked = (
                self.coupling is not None and self.coupling.time_scale < LAND_TIME_SCALE and dist > LAND_CHORD
            )
            if self.queued is None and (
                (slow and not braked and (progress >= LAND_PROGRESS or near))
                or (self.mode == Mode.SETTLING and self._settled(integ))
            ):
                self._land(integ)
            elif self.mode == Mode.SETTLING:
                self._check_settle_time()
        return cmd

    def _step_dmp(self, elapsed: float, tracking_error: float) -> tuple[Any, Any, Any]:
        """Advance the DMP by ``elapsed`` real seconds; its (x, dx/dt, d^2x/dt^2) to command.

        With temporal coupling the phase-stopping factor ``1 / (1 + a_e e^2)`` slows the DMP's whole time
        (phase and transformation system), else only its phase (inside the integrator). With temporal
        coupling the DMP's time is also the command stream's: after missed cycles it advances one cycle,
        as the stream does (the controller saw a missing packet and the arm held), so the play is delayed
        by them instead of jumping ahead of the command, which the limiter would then chase off the path.
        Without it the DMP steps the whole elapsed time (the phase stays true to the clock)."""
        coupling = self.coupling
        integ = self.integ
        assert integ is not None
        if coupling is None:
            integ.step(tracking_error, elapsed)
            return integ.x, integ.xd, integ.xdd
        a_e = self.config.generator.phase_stop_gain
        coupling.advance(self.dt, 1.0 / (1.0 + a_e * tracking_error * tracking_error))
        return coupling.x, coupling.v, coupling.a

    def _plan_ahead(self) -> None:
        """The idle part of a cycle, after its command is sent and its compute recorded: temporal coupling's
        planning (the look-ahead and its profile, :meth:`TemporalCoupling.plan_ahead`) in bounded slices
        until ``PLAN_RESERVE`` of the cycle before the next deadline, so that it never delays a cycle's
        command; nothing once the profile covers the whole play."""
        coupling = self.coupling
        if coupling is None or coupling.planned:
            return
        clock = self.clock
        until = self._next_deadline - round(PLAN_RESERVE * self._dt_ns)
        coupling.plan_ahead(lambda: clock.now_ns() < until)

    def _enter_settling(self) -> None:
        self._settle_since = self.cycle_index
        self._set_mode(Mode.SETTLING)

    def _check_settle_time(self) -> None:
        """End a run that stays in SETTLING beyond its bound with an error event and a smooth stop."""
        integ = self.integ
        assert integ is not None
        factor = self.config.generator.settle_timeout
        bound = max(factor * self._tau(), factor)
        if (self.cycle_index - self._settle_since) * self.dt > bound:
            goal = integ.goal_target
            error = norm3(self.limiter.position, goal)
            self.publish_event(
                "error",
                f"run did not land within {bound:.3g} s of SETTLING ({error * 1e3:.3f} mm from the goal); "
                "stopping",
            )
            self.stop("did not land")

    def _land(self, integ: Integrator) -> None:
        """Hand the last stretch to a ruckig move onto the goal itself (the DMP reaches g only
        asymptotically): from the command's state, per axis as fast as it moves now or as the direction to
        the goal allows at ``LAND_SPEED_CAP`` of the peak, the bounds together below that (so the speed stays
        under the landing rule's 5 %), braking at most ``LAND_ACCELERATION`` (or as hard as it already
        does)."""
        lim = self.limiter
        goal = integ.goal_target
        p, v, a = lim.position, lim.velocity, lim.acceleration
        dist = norm3(p, goal)
        cap = LAND_SPEED_CAP * self._peak_speed
        vmax, amax = [0.0] * 3, [0.0] * 3
        for i in range(3):
            share = abs(goal[i] - p[i]) / dist if dist > 0.0 else 0.0
            vmax[i] = max(abs(v[i]), cap * share, 1e-4 * share)
            amax[i] = max(1.01 * abs(a[i]), LAND_ACCELERATION)
        norm = norm3(vmax, (0.0, 0.0, 0.0))
        if norm > cap > 0.0:
            for i in range(3):
                vmax[i] *= cap / norm
        self._landing = True
        lim.land(goal, vmax, amax)

    def _settled(self, integ: Integrator) -> bool:
        lim = self.limiter
        v = lim.velocity
        speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        goal = integ.goal_target
        return (
            integ.finished
            and norm3(lim.position, goal) <= self.config.generator.settle_tolerance
            and speed <= REST_VELOCITY
        )

    def _retargeted(self, look_ahead: bool = True) -> None:
        """A goal or tau put in PLAYING/SETTLING: follow the DMP again (also while landing), look ahead anew
        (unless the path ahead is the same), and give SETTLING its full bound again."""
        self._landing = False
        self._settle_since = self.cycle_index
        if self.coupling is not None and look_ahead:
            self.coupling.restart()

    def _dmp_x(self) -> Any:
        """The DMP's position being played: with temporal coupling the interpolated point at the played
        nominal time (the integrator itself is up to one nominal step ahead of it)."""
        coupling, integ = self.coupling, self.integ
        assert integ is not None
        return coupling.x if coupling is not None else integ.x

    def _time_scaling(self) -> dict[str, float | None]:
        """``time_scale`` r in (0, 1] (the DMP's time runs at r times the requested rate; 1 without temporal
        coupling) and ``tau_eff`` = tau / r, s; both None when no DMP runs."""
        integ, coupling = self.integ, self.coupling
        if integ is None or self.mode not in (Mode.PLAYING, Mode.SETTLING):
            return {"time_scale": None, "tau_eff": None}
        r = coupling.time_scale if coupling is not None else 1.0
        return {"time_scale": r, "tau_eff": self._tau() / r}

    def _tau(self) -> float:
        """The requested duration of the running play (s)."""
        assert self.integ is not None
        return self.coupling.tau if self.coupling is not None else self.integ.tau
