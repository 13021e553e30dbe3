"""The generator loop: one hard-timed cycle per control period, from the bus inputs to the robot.

Each cycle k has the absolute deadline ``t_k = t_0 + k dt``. The loop sleeps to it, then (``after_wake``),
each step a call into the room that does it:

1. the inputs (:mod:`.inputs`): the newest goal, tau, stop and obstacles from the Zenoh subscribers and any
   message from the daemon's pipe, validated cheaply (a rejected value changes nothing and publishes an
   error event naming the key and the reason on ``events``);
2. the mode's state machine (``_advance``, here): in PLAYING/SETTLING the play (:mod:`.play`) steps the DMP
   by the elapsed time, slowed by the phase stopping error of the previous cycle, through the limiter; near
   the end it lands (a ruckig move onto the goal);
3. the robot I/O (:mod:`.arm_io`): the limiter's position sent (also the hold position in IDLE and HOLD: the
   controller expects a packet every cycle) and the reply read; the arm's health (:mod:`.health`) compares
   the reply with the healthy-arm model (a divergence beyond ``robot.feedback_tolerance`` for
   ``robot.feedback_time`` is a FAULT naming it) and computes the next cycle's phase stopping error. A FAULT
   cycle sends a blind stop or one NULL instead;
4. the telemetry (:mod:`.telemetry`): ``state`` every ``round(1 / (state_rate dt))`` cycles, a status to the
   daemon a few times a second and on every mode change, the once-a-second statistics summary, spread over
   cycles (``_publish_periodic``);
5. the run record (:mod:`.record`), when the loop has a ring: one fixed-size record of the cycle (the
   command sent, the reply, the DMP's state, the limiter, phase stopping, the healthy-arm model) packed into
   shared memory, which the daemon writes to the run's file off the cycle;
6. the idle time (:meth:`Player._plan_ahead`, after the cycle's compute is recorded): temporal coupling's
   planning of the rest of the play, in bounded slices until half a cycle before the next deadline.

A wake-up later than one cycle counts ``floor(lateness / dt)`` missed cycles; they are skipped, not caught
up: the deadlines move on, the DMP steps the whole elapsed time (the phase stays true to the clock) and the
limiter one cycle (the controller saw a missing packet, not a faster arm).

Modes: IDLE (at rest, ready) -> [APPROACH, a ruckig trajectory to the start] -> PLAYING (phase running)
-> SETTLING (phase done, until the command is at the goal and at rest) -> IDLE. A stop goes to STOPPING (a
jerk-limited stop) then HOLD. A lost link (no reply for ``robot.lost_after`` s) goes to FAULT with a blind
jerk-limited stop to rest sent all the same, then END. A controller alarm, an arm that does not follow or a
robot error go to FAULT sending NULL only (nothing moves; the replies keep the state true). Play is refused
until an ``ack``: answered by the next reply to a NULL (a closed session is re-opened one NULL per cycle,
the loop keeps its deadlines), IDLE at the arm's encoder pose if it reports no alarm. A queued plan starts
when the running motion's phase is 90 % done, from the commanded position and velocity, so the arm does not
stop between motions.

The rooms are parts of one object (:class:`GeneratorLoop` inherits them): the hot cycle calls each directly,
on the loop's own attributes, as one class would. Each room's module says what it owns and what it may touch
(docs/ARCHITECTURE.md draws them).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

from dmpd.bus.keys import Keys
from dmpd.config import Config
from dmpd.generator import messages
from dmpd.generator.arm_io import ArmIO
from dmpd.generator.health import ArmHealth
from dmpd.generator.inputs import Inputs
from dmpd.generator.limiter import Limiter
from dmpd.generator.modes import Mode
from dmpd.generator.play import Player
from dmpd.generator.record import CycleRing, Recording
from dmpd.generator.stats import CycleStats
from dmpd.generator.telemetry import Telemetry
from dmpd.generator.timing import Clock, RealClock
from dmpd.robot import Backend, RobotError, RobotState

log = logging.getLogger("dmpd.generator")
_perf_ns = time.perf_counter_ns


class GeneratorLoop(Player, ArmHealth, Inputs, Telemetry, Recording):
    """The loop, runnable in-process (tests, with a VirtualClock) and inside the generator process.

    ``backend``: a :class:`dmpd.robot.Backend` (not yet open). ``session``: a Zenoh session to subscribe and
    publish on, or None (no bus). ``clock``: RealClock (default) or VirtualClock. ``conn``: the pipe end to
    the daemon (``poll``/``recv``/``send``), or None; ``on_message`` receives every outgoing message too.
    ``keep``: cycles of statistics to keep in full (benchmarks). ``ring``: where each cycle's record goes
    (:class:`dmpd.generator.record.CycleRing`; None: nothing is recorded).
    """

    def __init__(
        self,
        config: Config,
        backend: Backend,
        session: Any = None,
        clock: Clock | None = None,
        conn: Any = None,
        on_message: Callable[[dict[str, Any]], None] | None = None,
        keep: int = 0,
        ring: CycleRing | None = None,
    ) -> None:
        self.config = config
        self.backend = backend
        self.clock: Clock = clock if clock is not None else RealClock()
        self.dt = config.robot.cycle
        self._dt_ns = round(self.dt * 1e9)
        self.limiter = Limiter(config.limits, config.workspace, self.dt)
        self.stats = CycleStats(keep=keep)
        self.arm_io = ArmIO(backend, self.clock, lambda ns: self.stats.record_put(ns), self._dt_ns)
        self.keys = Keys(config.zenoh.prefix)
        self.mode = Mode.IDLE
        self.shutdown_requested = False
        self.cycle_index = 0
        self._next_deadline = 0
        self._init_play()
        self._init_health(backend)
        self._init_inputs(conn, session)
        self._init_telemetry(session, on_message)
        self._init_recording(ring)

    # -- life cycle --------------------------------------------------------------------------------------
    def open(self) -> RobotState:
        """Open the robot (NULL), rest the limiter at its pose; IDLE. Raises RobotError."""
        state = self.backend.open()
        self.arm_io.opened(state)
        self.robot = state
        self.limiter.reset(state.pose[:3])
        self.feedback.reset(state.feedback_pose[:3], state.filtered_pose[:3])
        self._set_mode(Mode.IDLE)
        self._next_deadline = self.clock.now_ns() + self._dt_ns
        self._emit(messages.Ready([float(v) for v in state.pose]))
        self._emit_status()  # what the arm reported, at once (not a status period later)
        if state.alarm is not None:  # open, but nothing may move until the alarm is reset and acknowledged
            self._enter_fault(f"controller alarm {state.alarm}")
        return state

    def run(self, stop_after: float | None = None) -> None:
        """Cycle until a shutdown is requested (``request_shutdown``, a ``shutdown`` message, the pipe
        closing) or ``stop_after`` seconds of loop time passed; then stop smoothly (see ``finish``)."""
        end = None if stop_after is None else self.clock.now_ns() + round(stop_after * 1e9)
        try:
            while not self.shutdown_requested and (end is None or self.clock.now_ns() < end):
                self.cycle()
        except Exception as e:
            log.exception("generator error")
            self.abort(f"generator error: {type(e).__name__}: {e}")
            raise
        self.finish()

    def request_shutdown(self) -> None:
        """Ask ``run`` to stop smoothly and return (safe to call from a signal handler)."""
        self.shutdown_requested = True

    def finish(self, max_seconds: float = 5.0) -> None:
        """Stop the arm smoothly (jerk-limited, cycling on), then END the robot session."""
        if self.mode not in (Mode.FAULT, Mode.IDLE, Mode.HOLD):
            self.stop("shutdown")
        for _ in range(round(max_seconds / self.dt)):
            if (self.mode == Mode.FAULT and not self._blind_stop) or (
                self.mode in (Mode.IDLE, Mode.HOLD) and self.limiter.at_rest
            ):
                break
            self.cycle()
        self.arm_io.end(self._next_deadline)

    def abort(self, reason: str, max_seconds: float = 5.0) -> None:
        """After an error in the loop: the running plan ends by the fault, FAULT, a blind jerk-limited stop
        to rest (no reply is relied on, no other part of the cycle runs; each packet and the rest at its end
        go into the run record), then END. Never raises; the session is closed whatever happens."""
        try:  # the running plan ends by this fault, as in any FAULT (and its run record with the ramp)
            self._finished(stopped=True, fault=reason)
        except Exception:
            log.exception("abort: reporting the end of the plan failed")
        try:
            self.fault = self._fault_cause = reason
            self._emit(messages.Fault(reason))
            self.publish_event("error", f"FAULT: {reason}", fault=reason)
        except Exception:
            log.exception("abort: reporting the fault failed")
        try:
            lim = self.limiter
            if self.backend.is_open and lim.error is None:
                lim.stop()
                self.mode, self._blind_stop = Mode.FAULT, True  # what the ramp's records say
                for _ in range(round(max_seconds / self.dt)):
                    if lim.at_rest or lim.error is not None:
                        break
                    deadline = self._next_deadline
                    self.clock.sleep_until(deadline)
                    woke = self.clock.now_ns()
                    self._next_deadline += self._dt_ns
                    self.arm_io.send(lim.step())
                    self._record_stop(woke, woke - deadline, sent=True)
                self._blind_stop = False
                self._record_stop(self.clock.now_ns(), 0, sent=False)  # at rest: the run's record ends
        except Exception:
            log.exception("abort: the stop ramp failed")
        finally:
            self.mode = Mode.FAULT
            self.arm_io.end(self._next_deadline)

    def close(self) -> None:
        """Undeclare the subscribers and publishers (the session belongs to the caller)."""
        self._close_inputs()
        self._close_telemetry()

    # -- the cycle ---------------------------------------------------------------------------------------
    @property
    def next_deadline(self) -> int:
        """The absolute deadline (clock ns) of the next cycle."""
        return self._next_deadline

    def cycle(self) -> None:
        """One control cycle (see the module docstring): sleep to the deadline, then do the cycle's work."""
        self.clock.sleep_until(self._next_deadline)
        self.after_wake()

    def after_wake(self) -> None:
        """The work of one cycle, once woken at (or after) ``next_deadline`` by whatever slept: the steps of
        the module docstring. The robot I/O's time is not counted in the cycle's compute time."""
        clock, stats, arm_io = self.clock, self.stats, self.arm_io
        deadline = self._next_deadline
        woke = clock.now_ns()
        late = woke - deadline
        t0 = _perf_ns()
        reply = arm_io.take()  # 1. the controller's newest reply, paired with its packet
        t_io = _perf_ns()
        missed = arm_io.schedule(deadline, woke)
        if missed:
            stats.misses += missed
        self._reply(reply)  # 2. the arm's health
        self._poll_pipe()  # 3. the inputs
        self._poll_bus()
        command = self._advance((missed + 1) * self.dt)  # 4. the mode's state machine, the play
        io_ns = t_io - t0  # 5. the robot I/O: this cycle's packet
        sent = None
        if self.mode == Mode.FAULT:
            blind, packets = self._blind_stop, arm_io.lock.count
            io_ns += self._fault_cycle()
            if blind and arm_io.lock.count != packets:  # a command of the blind stop went out
                sent = self.limiter.position
        elif command is not None:
            t_io = _perf_ns()
            try:
                held = arm_io.send(command)  # 1: it left after its boundary, the last command held a cycle
            except RobotError as e:
                self._enter_fault(f"robot: {e}")
            else:
                stats.misses += held
                missed += held
                self.feedback.command(command, missed)
                sent = command
            io_ns += _perf_ns() - t_io
        self._next_deadline = arm_io.next_ns
        self.identification.cycle(self.mode.value, self.limiter.at_rest)  # the arm's model, at rest
        index = self.cycle_index = self.cycle_index + 1
        self._publish_periodic(index)  # 6. the telemetry
        if self.ring is not None:  # 7. the run record (its own cost counts in the cycle's compute)
            try:
                self._record_cycle(woke, late, _perf_ns() - t0 - io_ns, sent, reply, missed)
            except Exception as e:  # a record must never stop the arm: recording ends, the play goes on
                self._recording_failed(e)
        stats.record(late, _perf_ns() - t0 - io_ns)
        self._plan_ahead()  # the idle time: temporal coupling's planning, outside the compute measured

    def _advance(self, elapsed: float) -> list[float] | None:
        """The state machine for one cycle; returns the position to command, or None (FAULT)."""
        lim = self.limiter
        mode = self.mode
        if mode == Mode.FAULT:
            return None
        if mode in (Mode.PLAYING, Mode.SETTLING):
            return self._play_cycle(mode, elapsed)
        cmd = lim.step()
        if mode == Mode.APPROACH and lim.at_rest:
            plan = self.plan
            assert plan is not None
            self._start_integrator(plan, lim.position, None)
        elif mode == Mode.STOPPING and lim.at_rest and not self._begin_replacing():
            self._set_mode(Mode.HOLD)
        return cmd

    def _set_mode(self, mode: Mode, why: str = "") -> None:
        """Enter ``mode`` (``why``: for the event); a rest mode forgets the DMP. Reported by the telemetry."""
        if mode == self.mode:
            return
        old, self.mode = self.mode, mode
        self.identification.mode_changed(mode.value)
        if mode in (Mode.IDLE, Mode.HOLD, Mode.FAULT):
            self.integ = None
            self.coupling = None
        self._report_mode(old, why)
