"""The arm's health: what the controller's replies say about the arm, the faults, their acknowledgement.

Each reply is compared with the healthy-arm model of :mod:`dmpd.generator.feedback` as it was after the
packet the reply answers (``_reply``, the one comparison); the phase stopping error of the next DMP step is
computed from it here too (``_tracking_error``, the one place): ``e = |x_dmp - x_cmd + (p_healthy -
p_arm)|``, so a healthy arm never slows the phase and a lagging one makes it wait. A controller alarm, a
divergence held beyond ``robot.feedback_tolerance`` for ``robot.feedback_time``, a robot error or a lost link
make a FAULT (``_enter_fault``); a FAULT cycle (``_fault_cycle``) sends the blind stop of a lost link or a
diverging arm, else one NULL a cycle while the session is open or an acknowledgement waits; the replies of a
FAULT come to ``_fault_reply``. ``acknowledge`` is answered by the next reply to such a NULL: IDLE at the
arm's encoder pose if it reports no alarm. The in-process simulator with ``reset_on_ack`` (dmpd's default
``robot.sim_reset_on_ack``) is reset first, as an operator resets a real controller: it has no panel.

May touch: its own state (below), the limiter (a stop, a reset at the arm's pose), the mode (through the
loop's ``_set_mode``), the play (``_finished`` when a FAULT ends it), the robot I/O (:mod:`.arm_io`) and the
telemetry's ``_emit`` / ``publish_event``.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np

from dmpd.generator import messages
from dmpd.generator.arm_model import OnlineIdentification
from dmpd.generator.feedback import FeedbackModel
from dmpd.generator.limiter import LimiterMode
from dmpd.generator.modes import Mode
from dmpd.generator.vec3 import norm3
from dmpd.robot import Backend, InProcessSim, RobotError, RobotState

log = logging.getLogger("dmpd.generator")

ARRIVED_STEP = 1e-7
"""Encoder movement per cycle (m) below which the arm has come to rest after the command landed."""
ARRIVAL_WAIT = 1.0
"""Seconds a landed run waits at most for the arm's encoders to come to rest before measuring its error."""


class ArmHealth:
    """The arm's health, a part of :class:`dmpd.generator.loop.GeneratorLoop` (its state is the loop's)."""

    feedback: FeedbackModel
    robot: RobotState | None
    fault: str | None

    def _init_health(self, backend: Backend) -> None:
        rc = self.config.robot
        self.feedback = FeedbackModel(
            self.dt, backend.filter_ms, backend.servo_lag, rc.feedback_tolerance, rc.feedback_time
        )
        configured = {"filter_ms": backend.filter_ms, "servo_lag": backend.servo_lag, "dead_time": 0.0}
        self.identification = OnlineIdentification(
            self.dt, self.feedback, configured, self._emit, self.publish_event
        )
        self.robot = None  # the controller's last reply
        self.fault = None
        self.replies_missed = 0
        self.tracking_error = 0.0
        self._blind_stop = False  # FAULT: the stop ramp goes out, replies not relied on
        self._end_after_stop = False  # ... then END (a lost link)
        # (id, deadline ns, the first packet after it) of an acknowledgement being answered
        self._ack: tuple[Any, int, int] | None = None
        self._reset_for_ack = False  # the in-process simulator's reset is still to be done for it
        self._fault_cause: str | None = None  # what made the FAULT (self.fault may say an ack failed since)
        self._arrival_cycles = 0
        self._fb_step = math.inf  # encoder movement of the last reply, m
        self._fb_last = [0.0, 0.0, 0.0]

    def _tracking_error(self, cmd: Any, x: Any) -> float:
        """Phase stopping's error (m): the limiter's own lag plus the arm's lag behind a healthy arm along
        the motion, never an arm ahead (:meth:`FeedbackModel.phase_error`)."""
        return self.feedback.phase_error(
            x.tolist() if isinstance(x, np.ndarray) else x, cmd, self.limiter.velocity
        )

    def _reply(self, reply: RobotState | None) -> None:
        """This cycle's reply (None: none arrived). In FAULT see ``_fault_reply``. Otherwise it is compared
        with the model of the packet it answers (``arm_io.age``): FAULT on an alarm, a divergence held beyond
        the tolerance, or a lost link (then with the blind stop)."""
        if self.mode == Mode.FAULT:
            self._fault_reply(reply)
            return
        fb = self.feedback
        if reply is None:
            self.replies_missed += 1
            self.identification.record(None)
        else:
            self.robot = reply
            last = self._fb_last
            pose = reply.pose.tolist()  # Python floats, converted once for the comparison and the record
            encoders = reply.feedback_pose.tolist()
            p0, p1, p2 = encoders[0], encoders[1], encoders[2]
            d0, d1, d2 = p0 - last[0], p1 - last[1], p2 - last[2]
            self._fb_step = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            last[0], last[1], last[2] = p0, p1, p2
            self.identification.record(reply, pose, encoders)
            diverged = fb.compare(pose, last, self.arm_io.age)
            if reply.alarm is not None:
                self._enter_fault(f"controller alarm {reply.alarm}")
            elif diverged:  # the arm may still be following: stop smoothly
                self._enter_fault(fb.describe(), blind_stop=True)
        if self.limiter.mode != LimiterMode.HOLD:  # not at rest
            self._arrival_cycles = 0
        backend = self.backend
        if backend.link_lost and self.mode != Mode.FAULT:
            silent = backend.silent_for
            refused = backend.refused
            why = (
                f"; {refused} datagrams came but were refused, the last: {backend.refusal}"
                if refused and backend.refusal
                else ""
            )
            self._enter_fault(
                f"robot link lost: no reply for {1000 * silent:.0f} ms (lost_after "
                f"{1000 * self.backend.lost_after:.0f} ms){why}; stopping blind",
                blind_stop=True,
                end_session=True,
            )

    def _fault_reply(self, reply: RobotState | None) -> None:
        """A FAULT cycle's reply. During a blind stop it is not relied on (only shown). Otherwise it is the
        answer to a NULL: the state stays true, an acknowledgement is answered by it, and a link that stays
        silent is closed (nobody there: stop talking until an ack asks again)."""
        if self._blind_stop:
            if reply is not None:
                self.robot = reply
            return
        backend = self.backend
        if reply is not None:
            self.robot = reply
            fbp = reply.feedback_pose
            self.feedback.reset(fbp[:3], reply.filtered_pose[:3])
            self._fb_last[:] = (float(fbp[0]), float(fbp[1]), float(fbp[2]))
        if self._ack is not None:
            self._answer_ack(reply)
        elif reply is None and backend.link_lost:
            backend.close()

    def _arm_arrived(self, goal: Any) -> bool:
        """Once the command has landed: True when the arm's encoders have come to rest (or ARRIVAL_WAIT has
        passed) on the goal; a FAULT naming the distance if they came to rest elsewhere."""
        robot = self.robot
        if robot is None:
            return True
        if self._fb_step > ARRIVED_STEP and self._arrival_cycles * self.dt < ARRIVAL_WAIT:
            self._arrival_cycles += 1
            return False
        error = norm3(robot.feedback_pose, goal)
        tolerance = self.config.generator.settle_tolerance
        if error > tolerance:
            p = robot.feedback_pose
            self._enter_fault(
                f"the arm did not reach the goal: its encoders stand at ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) "
                f"m, {1000 * error:.2f} mm from it (tolerance {1000 * tolerance:.2f} mm)"
            )
            return False
        return True

    def _fault_cycle(self) -> int:
        """A FAULT cycle's packet; returns its nanoseconds (counted as the cycle's I/O). During a blind stop:
        the next stop command, unanswered; once at rest, END as a cycle's packet of its own (sent with the
        last command it would overwrite it in the controller's cycle). Otherwise, while the session is open or
        an ack waits: one NULL (its reply, in a later cycle, keeps the state true, answers an ack, re-opens a
        closed session: ``_fault_reply``)."""
        t_io = time.perf_counter_ns()
        backend, lim, arm_io = self.backend, self.limiter, self.arm_io
        if self._blind_stop:
            try:
                if not (lim.at_rest or lim.error is not None or not backend.is_open):
                    cmd = lim.step()
                    arm_io.send(cmd)
                    self.feedback.command(cmd)
                else:
                    self._blind_stop = False
                    if self._end_after_stop:
                        backend.close()
                        self.publish_event("info", "blind stop done: the arm is at rest, session ended (END)")
                    else:
                        self.publish_event(
                            "info", "blind stop done: the command is at rest; NULL from now on"
                        )
                    self._emit_status()
            except RobotError as e:
                self._blind_stop = False
                backend.close()
                self.publish_event("error", f"blind stop interrupted: {e}")
            return time.perf_counter_ns() - t_io
        if self._ack is None and not backend.is_open:
            return 0
        if self._reset_for_ack and isinstance(backend, InProcessSim):
            # its operator's RESET and start: the alarm's cause (the command it latched on) is gone, since
            # only NULLs went out since; the arm stays where it stopped, and the next NULL opens a session
            self._reset_for_ack = False
            backend.reset()
            self.publish_event("info", "acknowledging: the in-process simulated controller was reset")
        try:
            arm_io.probe()
        except RobotError as e:
            log.warning("probe: %s", e)
            backend.close()
        return time.perf_counter_ns() - t_io

    def _answer_ack(self, reply: RobotState | None) -> None:
        assert self._ack is not None
        ack_id, deadline, first = self._ack
        if reply is not None and self.arm_io.answered < first:
            reply = None  # a reply to a NULL from before the acknowledgement: it says nothing of now
        if reply is None:
            if self.clock.now_ns() < deadline:
                return  # keep knocking, one NULL per cycle
            self._ack = None
            self.backend.close()
            timeout = self.config.robot.open_timeout
            self._refault(
                f"acknowledged, but the robot does not answer (no reply within {timeout:g} s)", ack_id
            )
            return
        self._ack = None
        if reply.alarm is not None:
            self._refault(f"acknowledged, but the controller still reports {reply.alarm}", ack_id)
            return
        cleared = self._fault_cause
        self.arm_io.opened(reply)  # a session again: its counters may have started anew
        self.limiter.reset(reply.feedback_pose[:3])
        self.feedback.reset(reply.feedback_pose[:3], reply.filtered_pose[:3])
        self.fault = None
        self._set_mode(Mode.IDLE, "fault acknowledged")
        self._emit(messages.Acked(ack_id, ok=True, mode=self.mode.value, cleared=cleared))

    def acknowledge(self, ack_id: Any = None) -> None:
        """Acknowledge a FAULT. Answered (an ``acked`` message with ``id``) by the robot's next reply to a
        NULL, one NULL per cycle (a closed session is opened again that way, without blocking the loop),
        at most ``robot.open_timeout`` s: IDLE at the arm's encoder pose if it reports no alarm, else still
        FAULT with the reason. After a lost link the blind stop ends first. Without a FAULT: answered at
        once, nothing changes (a healthy session is not touched)."""
        if self.mode != Mode.FAULT:
            self._emit(messages.Acked(ack_id, ok=True, mode=self.mode.value, cleared=None))
            return
        timeout_ns = round(self.config.robot.open_timeout * 1e9)
        self._ack = (ack_id, self.clock.now_ns() + timeout_ns, self.arm_io.lock.count)
        backend = self.backend
        self._reset_for_ack = isinstance(backend, InProcessSim) and backend.reset_on_ack
        self.publish_event("info", "acknowledging: asking the robot (NULL)")

    def _refault(self, reason: str, ack_id: Any) -> None:
        self.fault = reason
        self._emit(messages.Fault(reason))
        self.publish_event("error", f"FAULT: {reason}", fault=reason)
        self._emit(messages.Acked(ack_id, ok=False, mode=self.mode.value, reason=reason))
        self._emit_status()

    def _enter_fault(self, reason: str, blind_stop: bool = False, end_session: bool = False) -> None:
        """FAULT for ``reason``. ``blind_stop``: the command comes to rest by the limiter's jerk-limited stop,
        sent without relying on the replies (a lost link; an arm that may still follow); ``end_session``:
        then END (a lost link). Without: nothing moves any more (an alarm: the controller stopped the arm)."""
        self._finished(stopped=True, fault=reason)
        self._drop_replacing(fault=reason)
        self.fault = self._fault_cause = reason
        self.queued = None
        self.integ = None
        self._blind_stop = blind_stop and self.backend.is_open
        self._end_after_stop = end_session
        if self._blind_stop:
            self.limiter.stop()
        self._emit(messages.Fault(reason))
        self.publish_event("error", f"FAULT: {reason}", fault=reason)
        self._set_mode(Mode.FAULT, reason)

    def _arm_status(self) -> dict[str, Any]:
        """What the controller last said: TCount, encoder pose, joints, alarm; and how far it diverges."""
        r, fb = self.robot, self.feedback
        return {
            "tcount": r.tcount if r is not None else None,
            "feedback_pose": r.feedback_pose.tolist() if r is not None else None,
            "joints": r.joints.tolist() if r is not None else None,
            "alarm": str(r.alarm) if r is not None and r.alarm is not None else None,
            "divergence": fb.divergence,
            "lag": math.sqrt(fb.lag[0] ** 2 + fb.lag[1] ** 2 + fb.lag[2] ** 2),
            "replies_missed": self.replies_missed,
            "lock": self.arm_io.lock_status(),
            "replies": {
                "late": getattr(self.backend, "late_replies", 0),
                "refused": self.backend.refused,
                "refusal": self.backend.refusal,
            },
            "session": self.backend.is_open,
            "blind_stop": self._blind_stop,
            "acknowledging": self._ack is not None,
            "model": self.identification.status(),
        }
