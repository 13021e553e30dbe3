"""A simulated MELFA controller running a ``Mxt 1,0,<filter ms>`` program (mm, rad, one cycle per step).

The model, per control cycle of length dt (the controller's clock):

* command c: the last MOVE pose received (x, y, z mm; a, b, c rad), held when a cycle passes without one;
* Mxt filter, first order with time constant T_f = filter_ms / 1000:
  ``f_k = f_{k-1} + k_f (c - f_{k-1})``, ``k_f = 1 - exp(-dt / T_f)`` (k_f = 1 for filter 0), angles wrapped;
* joints: ``q_k = IK(f_k)`` warm-started from ``q_{k-1}`` (RV-3SB, :mod:`dmpd.robot.kinematics`);
* servo lag, first order with time constant T_s behind the joints ``d`` cycles ago (``d = round(dead_time /
  dt)``, 0 by default): ``qfb_k = qfb_{k-1} + k_s (q_{k-d} - qfb_{k-1})``, and the encoder pose is
  ``FK(qfb_k)``. (A servo whose encoders answer d cycles late: what :mod:`dmpd.robot.identify` measures.)

Alarms latch until :meth:`SimController.reset`; the arm stops where its encoders are and refuses to move
meanwhile. ``speed_exceed``: ``|q_k - q_{k-1}| / dt`` exceeds a joint's speed limit (a command jump the
filter cannot smooth). ``out_of_reach``: the commanded pose puts the wrist beyond the arm's reach, or IK finds
no solution for the filtered pose (the message says whether the position or the orientation was not reached,
and where J5 stood: near 0 the wrist is singular). ``joint_range``: the solution leaves a joint range.
``comm_timeout``: more than ``timeout_cycles`` consecutive cycles pass without a packet (TCount counts
every such cycle); the Mxt line then ends and the controller answers nothing until reset.

The controller serves the first client address that sends a packet; packets from other addresses, and
datagrams that are not MXT packets, are counted, logged and dropped. END ends ``Mxt`` as on a real controller:
the program runs on to its ``End`` and the controller answers nothing until it is restarted
(:meth:`SimController.reset`, the operator starting the program again). With ``loop_after_end`` the
simulated program loops back to ``Mxt`` instead, so the next session needs no restart (the demo uses this).
Alarms are reported on the controller's output
signals: a client that asks for output signals (RecvIOType = 1) from bit ``alarm_bit_top`` gets the alarm
number (:data:`dmpd.robot.state.ALARM_NUMBERS`) in IoData. As on the real controller, TCount wraps at 16 bits
and restarts at 0 with Mxt, and the reply's CCount is the controller's own count of communications (the
PC's CCount is not echoed).

Faults are injected on request (:meth:`SimController.inject`, :class:`Faults`), to show how the PC side copes
with a controller that misbehaves: an alarm, an arm that follows ``lag`` cycles late (the command monitor and
the encoders both lag), a frozen arm (it stops following, the replies go on and report no alarm), every k-th
reply dropped, replies sent ``late`` seconds after the packet (over UDP; in-process a late reply is a missing
one).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Hashable
from dataclasses import dataclass, field, fields

import numpy as np

from . import codec
from .codec import Command, IOType, Joint, Monitor, Packet, Pose, Pulse
from .kinematics import HOME_JOINTS, RV3SB, Arm, IKResult, forward, inverse, wrist_reach
from .state import Alarm

log = logging.getLogger("dmpd.robot.sim")

PULSES_PER_RAD = 2**20 / (2 * math.pi)
"""Nominal encoder resolution of the simulated servos (one 20-bit turn per joint revolution)."""

DEFAULT_ALARM_BIT_TOP = 900
"""First output signal bit on which the simulator reports its alarm number."""


@dataclass
class SimConfig:
    """Parameters of the simulated controller (seconds, ms as MELFA names them, rad).

    ``timeout_cycles``: the Mxt line's MXTTOUT, consecutive cycles without a packet counted from Mxt's start
    (-1: never, the commissioning setting of docs/melfa.md). ``reply``: ``"boundary"``, the controller's own
    clock (packets taken at its cycle boundaries, answered there plus ``reply_delay`` cycles, 0-2; its cycle
    is ``cycle (1 + drift)``, its first boundary ``phase`` of a cycle after its start), or ``"immediate"``,
    one model cycle per packet answered at once (the PC's clock; unit tests) - see
    :mod:`dmpd.robot.clocked`. ``pre_h7``: answer 64-byte packets as controller software older than H7 does
    (no RecvType1..3). ``alarm_stops_program``: an alarm stops the robot program, so after the reply that
    reports it the controller answers nothing until reset, as a real one; False keeps answering (with the
    alarm on the output signals).
    """

    cycle: float = 0.00711
    filter_ms: float = 10.0
    servo_lag: float = 0.02
    dead_time: float = 0.0
    timeout_cycles: int = -1
    speed_margin: float = 1.0
    alarm_bit_top: int = DEFAULT_ALARM_BIT_TOP
    structural_flags: tuple[int, int] = (7, 0)
    initial_joints: tuple[float, ...] = tuple(HOME_JOINTS)
    arm: Arm = field(default=RV3SB)
    loop_after_end: bool = False
    reply: str = "boundary"
    reply_delay: int = 0
    drift: float = 0.0
    phase: float = 0.5
    pre_h7: bool = False
    alarm_stops_program: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cycle) and self.cycle > 0):
            raise ValueError(f"cycle: must be a positive number of seconds, got {self.cycle!r}")
        if not (math.isfinite(self.filter_ms) and self.filter_ms >= 0):
            raise ValueError(f"filter_ms: must be >= 0 ms, got {self.filter_ms!r}")
        if not (math.isfinite(self.servo_lag) and self.servo_lag >= 0):
            raise ValueError(f"servo_lag: must be >= 0 s, got {self.servo_lag!r}")
        if not (math.isfinite(self.dead_time) and 0 <= self.dead_time <= 1):
            raise ValueError(
                f"dead_time: must be 0..1 s (whole cycles of the encoders' delay), got {self.dead_time!r}"
            )
        if not isinstance(self.timeout_cycles, int) or self.timeout_cycles < -1:
            raise ValueError(
                f"timeout_cycles: must be an integer >= -1 (-1 = never), got {self.timeout_cycles!r}"
            )
        if not (math.isfinite(self.speed_margin) and self.speed_margin > 0):
            raise ValueError(f"speed_margin: must be > 0, got {self.speed_margin!r}")
        if self.reply not in ("boundary", "immediate"):
            raise ValueError(f"reply: must be 'boundary' or 'immediate', got {self.reply!r}")
        if isinstance(self.reply_delay, bool) or self.reply_delay not in (0, 1, 2):
            raise ValueError(f"reply_delay: must be 0, 1 or 2 cycles, got {self.reply_delay!r}")
        if not (
            isinstance(self.drift, (int, float)) and math.isfinite(self.drift) and abs(self.drift) <= 0.01
        ):
            raise ValueError(f"drift: must be a fraction within +-0.01 (1 %), got {self.drift!r}")
        if not (isinstance(self.phase, (int, float)) and 0 <= self.phase < 1):
            raise ValueError(f"phase: must be a fraction of a cycle in [0, 1), got {self.phase!r}")
        if not 0 <= self.alarm_bit_top <= 0xFFFF:
            raise ValueError(f"alarm_bit_top: must fit 16 bits, got {self.alarm_bit_top!r}")
        if len(self.initial_joints) != 6:
            raise ValueError(f"initial_joints: needs 6 values (rad), got {len(self.initial_joints)}")
        q = np.asarray(self.initial_joints, dtype=float)
        if not np.all((q >= self.arm.q_min) & (q <= self.arm.q_max)):
            raise ValueError("initial_joints: outside the arm's joint ranges")


@dataclass
class Faults:
    """Controller faults injected on request (all off by default).

    ``lag``: the arm follows the commands this many cycles late (command monitor and encoders alike);
    ``freeze``: the arm stops following, the replies go on without an alarm; ``drop_every``: every k-th reply
    is not sent (0: none); ``late``: seconds each reply is held back before it is sent (UDP server only; the
    in-process simulator treats a late reply as missing).
    """

    lag: int = 0
    freeze: bool = False
    drop_every: int = 0
    late: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.lag, bool) or not isinstance(self.lag, int) or not 0 <= self.lag <= 10000:
            raise ValueError(f"lag: must be an integer number of cycles in 0..10000, got {self.lag!r}")
        if not isinstance(self.freeze, bool):
            raise ValueError(f"freeze: must be true or false, got {self.freeze!r}")
        if isinstance(self.drop_every, bool) or not isinstance(self.drop_every, int) or self.drop_every < 0:
            raise ValueError(f"drop_every: must be an integer >= 0 (0: none), got {self.drop_every!r}")
        if not (isinstance(self.late, (int, float)) and math.isfinite(self.late) and 0 <= self.late <= 10):
            raise ValueError(f"late: must be 0..10 s, got {self.late!r}")


FAULT_NAMES = ("alarm", *(f.name for f in fields(Faults)))
"""What :meth:`SimController.inject` and ``dmpd-melfa-sim --fault`` accept."""


def parse_faults(spec: str) -> dict[str, object]:
    """``"lag=10,drop_every=5,late=0.02,freeze,alarm=speed_exceed"`` -> inject() keywords; ValueError naming
    the part that is wrong."""
    out: dict[str, object] = {}
    for part in filter(None, (p.strip() for p in spec.split(","))):
        name, _, value = part.partition("=")
        name = name.strip().replace("-", "_")
        if name not in FAULT_NAMES:
            raise ValueError(f"fault {name!r}: unknown (known: {', '.join(FAULT_NAMES)})")
        try:
            if name == "alarm":
                out[name] = value or "speed_exceed"
            elif name == "freeze":
                out[name] = value.lower() not in ("0", "false", "no", "off") if value else True
            elif name == "late":
                out[name] = float(value)
            else:
                out[name] = int(value)
        except ValueError:
            raise ValueError(f"fault {name}: bad value {value!r}") from None
    return out


def check_faults(faults: dict[str, object], current: Faults | None = None) -> Faults:
    """The :class:`Faults` that ``faults`` (inject keywords) make of ``current``; ValueError naming a bad
    one. ``alarm`` is checked to be a code and left out."""
    unknown = sorted(set(faults) - set(FAULT_NAMES))
    if unknown:
        raise ValueError(f"fault {unknown[0]!r}: unknown (known: {', '.join(FAULT_NAMES)})")
    alarm = faults.get("alarm")
    if alarm is not None and not (isinstance(alarm, str) and alarm):
        raise ValueError(f"alarm: expected an alarm code, got {alarm!r}")
    base = current if current is not None else Faults()
    values = {f.name: getattr(base, f.name) for f in fields(Faults)}
    values.update((k, v) for k, v in faults.items() if k != "alarm")
    return Faults(**values)  # type: ignore[arg-type]


def unreached(pose: np.ndarray, ik: IKResult) -> str:
    """What an inverse kinematics that did not converge failed at, for the out_of_reach alarm: the position or
    the orientation (by how much), and J5 where it stopped (near 0 the wrist is singular: the orientation
    about the forearm cannot be held)."""
    where = f"pose ({pose[0]:.1f}, {pose[1]:.1f}, {pose[2]:.1f}) mm"
    j5 = f"J5 at {math.degrees(ik.q[4]):.1f} deg"
    rot = f"{math.degrees(ik.orientation_error):.2g} deg"
    if ik.position_error <= POSITION_TOL:
        singular = " (the wrist is singular at J5 = 0)" if abs(ik.q[4]) < SINGULAR_J5 else ""
        return f"{where}: orientation not reached (off by {rot}), {j5}{singular}"
    return f"{where}: position not reached (off by {ik.position_error:.2f} mm, orientation by {rot}), {j5}"


POSITION_TOL = 1e-3
"""mm: the inverse kinematics' position tolerance (:func:`dmpd.robot.kinematics.inverse`)."""
SINGULAR_J5 = math.radians(10.0)
"""|J5| below which an orientation the inverse kinematics missed is said to be the wrist singularity's."""


def _wrap(angle: float) -> float:
    """Angle in [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


class SimController:
    """The controller model: feed it MXT datagrams, get MXT replies (see the module docstring)."""

    def __init__(self, config: SimConfig | None = None, **options: object) -> None:
        if config is not None and options:
            raise ValueError("SimController: give either a SimConfig or keyword options, not both")
        self.config = config if config is not None else SimConfig(**options)  # type: ignore[arg-type]
        cfg = self.config
        self.k_filter = 1.0 if cfg.filter_ms == 0 else 1.0 - math.exp(-cfg.cycle / (cfg.filter_ms / 1000.0))
        self.k_servo = 1.0 if cfg.servo_lag == 0 else 1.0 - math.exp(-cfg.cycle / cfg.servo_lag)
        self.dead_cycles = round(cfg.dead_time / cfg.cycle)
        self._qd_limit = np.asarray(cfg.arm.qd_max) * cfg.speed_margin
        self._received: list[tuple[float, float, float]] = []
        self.record = True
        """Keep every MOVE position (``received``, for tests); off in a long-running generator, where the
        record would grow by every cycle of every play."""
        self._reply_buf = bytearray(codec.PACKET_SIZE)
        self.dropped_foreign = 0
        self.dropped_malformed = 0
        self.cycles = 0
        self.q = np.array(cfg.initial_joints, dtype=float)
        self.q_feedback = self.q.copy()
        self._servo_input: deque[np.ndarray] = deque()  # the joints of the last dead_cycles cycles
        self.faults = Faults()
        self._replies = 0
        self._restart()

    # ----------------------------------------------------------------------------------------- state
    def _restart(self) -> None:
        cfg = self.config
        self.filtered = forward(cfg.arm, self.q)
        self.command = self.filtered.copy()
        self.extra = (0.0, 0.0)
        self.flags = cfg.structural_flags
        self.client: Hashable | None = None
        self.moving = False
        self.active = True
        self.tcount = 0
        self.ccount = 0
        self.missed_in_row = 0
        self.alarm: Alarm | None = None
        self._stop_program = False
        self.executing = self.command.copy()  # the command the servos work on (lags it with faults.lag)
        self._servo_input.clear()
        self._history: deque[np.ndarray] = deque()

    @property
    def received(self) -> np.ndarray:
        """Every MOVE position received, in order, as an (n, 3) array in metres."""
        if not self._received:
            return np.empty((0, 3))
        return np.asarray(self._received) / 1000.0

    @property
    def received_mm(self) -> list[tuple[float, float, float]]:
        """Every MOVE position received, in order, in mm as the packets carried them."""
        return self._received

    @property
    def feedback_pose(self) -> np.ndarray:
        """Encoder pose (mm, rad)."""
        return forward(self.config.arm, self.q_feedback)

    def inject(self, **faults: object) -> None:
        """Inject faults (see :class:`Faults`; ``alarm=<code>`` latches that alarm now). Names not given keep
        their value; ValueError naming a bad one, and then nothing changes."""
        self.faults = check_faults(faults, self.faults)
        alarm = faults.get("alarm")
        log.warning("faults injected: %s%s", self.faults, f", alarm {alarm}" if alarm else "")
        if alarm:
            self._raise(str(alarm), "injected")

    def clear_faults(self) -> None:
        """Back to a healthy controller (a latched alarm stays until reset)."""
        self.faults = Faults()
        self._history.clear()

    def reset(self) -> None:
        """Clear a latched alarm and start the program again (the operator's reset and start): a new NULL
        then starts a new session.

        The arm stays where it stopped; the command, filter and counters restart from there. Injected
        faults stay (they are the controller's condition, not a state of the program).
        """
        if self.alarm is not None:
            log.info("alarm reset: %s", self.alarm)
        else:
            log.info("reset (no alarm latched)")
        self._restart()

    # ----------------------------------------------------------------------------------------- cycle
    def _end_program(self, why: str) -> None:
        self._stop_program = False
        self.active = False
        self.client = None
        self.moving = False
        log.error(why)

    def _raise(self, code: str, message: str) -> None:
        """Latch an alarm; the arm stops where its encoders are (servo command = feedback). With
        ``alarm_stops_program`` the program stops after the next reply (which reports the alarm)."""
        self.alarm = Alarm(code, message)
        self._stop_program = self.config.alarm_stops_program
        self.q[:] = self.q_feedback
        self._servo_input.clear()
        self.filtered = forward(self.config.arm, self.q)
        log.error("ALARM %s: %s", code, message)

    def step(self) -> None:
        """Advance one control cycle towards the held command (filter, IK, checks, servo lag)."""
        self.cycles += 1
        arm = self.config.arm
        if self.faults.freeze:
            return  # the arm stands; nothing of it moves, nothing is reported
        target = self.command
        lag = self.faults.lag
        if lag:
            self._history.append(self.command.copy())
            while len(self._history) > lag + 1:
                self._history.popleft()
            target = self._history[0]
        elif self._history:
            self._history.clear()
        self.executing = target
        if self.alarm is None and self.moving:
            f = self.filtered.copy()
            k = self.k_filter
            for i in range(3):
                f[i] += k * (target[i] - f[i])
            for i in range(3, 6):
                f[i] = _wrap(f[i] + k * _wrap(target[i] - f[i]))
            ik = inverse(arm, f, self.q)
            if not ik.converged:
                self._raise("out_of_reach", unreached(f, ik))
            else:
                self._check_and_move(f, ik.q)
        q = self.q
        if self.dead_cycles:  # the servos work on the joints of dead_cycles cycles ago
            inputs = self._servo_input
            inputs.append(q.copy())
            if len(inputs) > self.dead_cycles + 1:
                inputs.popleft()
            q = inputs[0]  # q_{k-d} (the oldest there is in the first d cycles: the arm was at rest)
        if self.k_servo == 1.0:
            self.q_feedback[:] = q
        else:
            self.q_feedback += self.k_servo * (q - self.q_feedback)

    def _check_and_move(self, filtered: np.ndarray, q: np.ndarray) -> None:
        arm = self.config.arm
        for i in range(6):
            if not arm.q_min[i] <= q[i] <= arm.q_max[i]:
                self._raise(
                    "joint_range",
                    f"J{i + 1} would be at {math.degrees(q[i]):.1f} deg, outside "
                    f"{math.degrees(arm.q_min[i]):.0f}..{math.degrees(arm.q_max[i]):.0f} deg",
                )
                return
        speed = np.abs(q - self.q) / self.config.cycle
        over = speed > self._qd_limit
        if over.any():
            i = int(np.argmax(speed / self._qd_limit))
            self._raise(
                "speed_exceed",
                f"J{i + 1} would move at {math.degrees(speed[i]):.0f} deg/s, limit "
                f"{math.degrees(self._qd_limit[i]):.0f} deg/s",
            )
            return
        self.filtered = filtered
        self.q = q

    def miss(self) -> None:
        """One cycle passed without a packet from the client (the PC was late or silent).

        Counted in TCount once the client is moving. The Mxt line's timeout counts consecutive empty cycles
        from Mxt's start (a PC that starts after it times out too, as tork-a found on real controllers):
        more than ``timeout_cycles`` of them latch the comm_timeout alarm and end the Mxt line (no more
        replies until reset).
        """
        if not self.active:
            self.step()
            return
        if self.moving:
            self.tcount = (self.tcount + 1) & 0xFFFF
        self.missed_in_row += 1
        self.step()
        limit = self.config.timeout_cycles
        if limit >= 0 and self.missed_in_row > limit:
            if self.alarm is None:
                self._raise(
                    "comm_timeout", f"no packet for {self.missed_in_row} cycles (limit {limit}); Mxt ended"
                )
            self._end_program("the Mxt line timed out: no replies until reset")
        elif self._stop_program:  # an alarm in a cycle without a packet: nobody is told, the program stops
            self._end_program("the alarm stopped the robot program: no replies until reset")

    # ----------------------------------------------------------------------------------------- packets
    def admits(self, data: bytes | bytearray | memoryview, sender: Hashable) -> Packet | None:
        """Whether a datagram arriving now is a candidate command: Mxt running, an MXT packet, from the
        session's client (or the first); counts, logs and refuses everything else (on its own clock the
        controller judges each datagram on receipt, so a stray one never overwrites the client's)."""
        if not self.active:
            log.debug("Mxt not running: datagram from %s ignored", sender)
            return None
        try:
            packet = codec.decode(data, reply=False)
        except codec.CodecError as exc:
            self.dropped_malformed += 1
            log.warning("dropped a datagram from %s: %s", sender, exc)
            return None
        if self.client is not None and sender != self.client:
            self.dropped_foreign += 1
            log.warning("dropped a packet from %s: the session belongs to %s", sender, self.client)
            return None
        return packet

    def exchange(self, data: bytes | bytearray | memoryview, sender: Hashable) -> bytes | None:
        """One datagram from ``sender``, one control cycle: the reply bytes, or None if unanswered."""
        packet = self.admits(data, sender)
        return None if packet is None else self.take(packet, sender)

    def take(self, packet: Packet, sender: Hashable) -> bytes | None:
        """One control cycle on an admitted packet (:meth:`admits`): the reply bytes, or None if unanswered
        (Mxt has stopped since the packet arrived, or the reply is dropped by a fault)."""
        if not self.active:
            return None
        if self.client is None:
            self.client = sender
            log.info("session opened by %s", sender)
        self.missed_in_row = 0
        self.ccount = (self.ccount + 1) & 0xFFFFFFFF
        if packet.command == Command.MOVE:
            self._take_move(packet)
        elif packet.command == Command.END:
            self.step()
            reply = self._reply(packet)
            self.client = None
            self.moving = False
            if self.config.loop_after_end:
                log.info("session ended by %s; the program loops back to Mxt", sender)
            else:
                self.active = False
                log.info("session ended by %s; Mxt returned, the program ended (restart it: reset)", sender)
            return reply
        elif packet.command != Command.NULL:
            log.warning("packet from %s has unknown command %d: treated as NULL", sender, packet.command)
        self.step()
        reply = self._reply(packet)
        if self._stop_program:  # this reply still reports the alarm, then nothing answers
            self._end_program("the alarm stopped the robot program: no replies until reset")
        self._replies += 1
        k = self.faults.drop_every
        if k and self._replies % k == 0:
            log.debug("reply %d dropped (drop_every %d)", self._replies, k)
            return None
        return reply

    def _take_move(self, packet: Packet) -> None:
        pose = packet.dat
        if packet.send_type != Monitor.POSE or not isinstance(pose, Pose):
            log.warning("MOVE with SendType %d ignored: Mxt 1,0 takes XYZ poses", packet.send_type)
            return
        if self.record:
            self._received.append((pose.x, pose.y, pose.z))
        if not self.moving:
            log.info("first MOVE: the arm follows the commands")
            self.moving = True
        if self.alarm is not None or self.faults.freeze:
            return
        target = np.array([pose.x, pose.y, pose.z, pose.a, pose.b, pose.c])
        if not np.all(np.isfinite(target)):
            self._raise("out_of_reach", "the command pose is not a finite number")
            return
        # like a controller, check the target itself first: the filter must not creep towards the impossible.
        distance, least, greatest = wrist_reach(self.config.arm, target)
        if not least <= distance <= greatest:
            self._raise(
                "out_of_reach",
                f"pose ({pose.x:.1f}, {pose.y:.1f}, {pose.z:.1f}) mm puts the wrist {distance:.1f} mm "
                f"from the shoulder, the arm reaches {least:.1f}..{greatest:.1f} mm",
            )
            return
        self.command[:] = target
        self.extra = (pose.l1, pose.l2)
        self.flags = (pose.sflg1, pose.sflg2)

    def _monitor(self, code: int) -> codec.Slot:
        if code == Monitor.NONE:
            return None
        if code in (Monitor.POSE, Monitor.FPOSE, Monitor.FB_POSE):
            p = self.executing if code == Monitor.POSE else self.filtered
            if code == Monitor.FB_POSE:
                p = self.feedback_pose
            return Pose(*(float(v) for v in p), *self.extra, *self.flags)
        if code == Monitor.JOINT:  # the joints of the command itself (before the filter)
            return Joint(*(float(v) for v in self._command_joints()))
        if code in (Monitor.FJOINT, Monitor.FB_JOINT):
            q = self.q_feedback if code == Monitor.FB_JOINT else self.q
            return Joint(*(float(v) for v in q))
        if code in (Monitor.PULSE, Monitor.FPULSE, Monitor.FB_PULSE):
            q = self.q_feedback if code == Monitor.FB_PULSE else self.q
            return Pulse(*(round(v * PULSES_PER_RAD) for v in q))
        if code in (Monitor.CMDCUR, Monitor.FBKCUR):
            return Pulse(0, 0, 0, 0, 0, 0)  # motor currents are not modelled
        return None

    def _command_joints(self) -> np.ndarray:
        """IK of the command in force, warm-started from the filtered command's joints (those if none)."""
        ik = inverse(self.config.arm, self.executing, self.q)
        return ik.q if ik.converged else self.q

    def _reply(self, cmd: Packet) -> bytes:
        reply = Packet(
            command=cmd.command,
            send_type=cmd.recv_type,
            recv_type=cmd.recv_type,
            dat=self._monitor(cmd.recv_type),
            tcount=self.tcount,
            ccount=self.ccount,
            recv_type1=cmd.recv_type1,
            dat1=self._monitor(cmd.recv_type1),
            recv_type2=cmd.recv_type2,
            dat2=self._monitor(cmd.recv_type2),
            recv_type3=cmd.recv_type3,
            dat3=self._monitor(cmd.recv_type3),
        )
        if cmd.recv_io_type in (IOType.OUTPUT, IOType.INPUT):
            reply.send_io_type = cmd.recv_io_type
            reply.bit_top = cmd.bit_top
            reply.bit_mask = cmd.bit_mask
            if cmd.recv_io_type == IOType.OUTPUT and cmd.bit_top == self.config.alarm_bit_top:
                reply.io_data = self.alarm.number if self.alarm is not None else 0
        codec.encode_into(reply, self._reply_buf, reply=True)
        if self.config.pre_h7:  # older software: the first 64 bytes, no RecvType1..3 slots
            return bytes(self._reply_buf[: codec.PRE_H7_SIZE])
        return bytes(self._reply_buf)
