"""The run record's hand-over: each cycle's fixed-size record and the events, through a preallocated ring.

The hard-timed cycle must not write files, encode JSON or take a lock: it packs one fixed-size record of
what it did into the next slot of a ring in shared memory, with one ``struct.pack_into`` (no allocation
beyond the argument tuple and the DMP vectors' bytes), and moves the ring's counter on; the daemon
(:mod:`dmpd.runs`) takes what is new a few times a second, decodes it (the reply's datagram with the
backends' own parser) and writes the run's MCAP file. The reply goes in as the 196 bytes the controller
sent (``RobotState.datagram``), one copy instead of four arrays and three counters; what can be worked out
later (the phase's progress from ``s`` and the motion's ``alpha``) is, off the cycle. Events (rare: mode
changes, refusals, faults) go into a second ring of fixed-size text slots, each stamped with the cycle it
happened in, so the writer can put them in order with the cycles.

Layout of the buffer (little-endian)::

    header   HEADER: cycles written (u64), events written (u64), slots per ring (u32, u32), version (u32), 0
    cycles   CYCLE_SLOTS x SLOT          (record k in slot k % CYCLE_SLOTS: SLOT_STRUCT, padded to doubles)
    events   EVENT_SLOTS x EVENT_SIZE    (cycle i64, length u32, UTF-8 JSON; longer text is cut and marked)

One writer (the generator's loop thread) and one reader (the daemon). The writer fills slot ``k % n`` and
then sets the counter to ``k + 1``; the reader reads the counter, copies the slots it has not seen, then
reads the counter again: a slot the writer may have reused meanwhile (counter moved on by a whole ring minus
one) is discarded and counted as lost, never returned torn. A daemon that does not read for
``CYCLE_SLOTS`` cycles (~29 s at 7.1 ms) loses the oldest records, not the cycle's timing.

A cycle record as packed (``SLOT_STRUCT``, in order): ``cycle``, ``t_ns`` (the loop's clock at the wake-up),
``late_ns``, ``compute_ns`` (the cycle's work before the record, I/O excluded), the reply's ``arrival_ns``,
``mode`` (index into ``MODES``), ``flags`` (``FLAG_*``), ``missed`` (cycles without a packet: woke late or
sent late), ``obstacles`` (how many are in force), ``age`` (of the reply: packets sent after the one it
answers), the reply's ``alarm`` (its number, 0: none; the text comes as an event), ``run`` (the running
plan's run id, else empty), ``last_run`` (the run that ended last: a stop ramp after a run belongs to it),
then doubles (metres, seconds, radians; NaN where there is nothing): the command sent ``cmd_*``, the DMP's
phase ``s``, its motion's ``alpha``, ``time_scale`` r, ``tau``, the phase stopping error ``e`` and factor
``phase_factor`` 1 / (1 + a_e e^2), the limiter's velocity ``v_*``, the divergence, the arm's lag behind the
healthy-arm model ``lag_*`` (its prediction of the encoders is encoders + lag); then the DMP's position and
velocity ``dmp_*``/``dmp_v_*``, its goal filter's offset ``g_*`` and target ``goal_*`` (each the three
doubles' bytes), and the reply's datagram (zeros: no reply). :func:`decode_cycle` turns it into ``FIELDS``:
the same with ``g_*`` the filtered goal, ``progress`` = min(1, -ln(s) / alpha), and the reply's ``tcount``,
``ccount``, ``io_word``, command monitor ``pose_*``, filtered ``filt_*``, encoders ``enc_*`` (x, y, z, a, b,
c) and ``j1..j6``.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import Any

import numpy as np

from dmpd.generator.limiter import LimiterMode
from dmpd.generator.modes import Mode
from dmpd.robot import codec
from dmpd.robot.session import MxtSession

MODES = tuple(m.value for m in Mode)
"""Mode names by the index a cycle record carries."""
RUN_ID_BYTES = 48
"""A run id longer than this is cut in the record (the daemon's ids are 12 characters, identify's ~40)."""

FLAG_SENT = 1
"""A command went out this cycle (else NULL, END or nothing: FAULT)."""
FLAG_REPLY = 2
"""A reply arrived this cycle (the reply fields are its)."""
FLAG_LIMITED = 4
"""The limiter changed the DMP's state this cycle (it did not pass it through)."""
FLAG_LANDING = 8
"""The last stretch: a ruckig move onto the goal."""
FLAG_AT_REST = 16
"""The limiter's command is at rest."""
FLAG_BLIND_STOP = 32
"""FAULT: the blind stop ramp is going out (the replies are not relied on)."""
FLAG_DMP = 64
"""A DMP runs (the DMP fields are its)."""
FLAG_COUPLING = 128
"""Temporal coupling slows the DMP's time (``time_scale``)."""
FLAG_EXTRA = 256
"""A reply only: one the cycle read with a newer one (or overtaken on the way), which the loop did not use;
the record carries the reply's fields, nothing else of the cycle (it comes before the cycle's own)."""

_HEAD = (
    ("cycle", "q"),
    ("t_ns", "q"),
    ("late_ns", "q"),
    ("compute_ns", "q"),
    ("arrival_ns", "q"),
    ("mode", "B"),
    ("flags", "H"),
    ("missed", "H"),
    ("obstacles", "H"),
    ("age", "h"),
    ("alarm", "I"),
    ("run", f"{RUN_ID_BYTES}s"),
    ("last_run", f"{RUN_ID_BYTES}s"),
)


def _xyz(name: str) -> list[str]:
    return [f"{name}_{a}" for a in "xyz"]


def _pose(name: str) -> list[str]:
    return [f"{name}_{a}" for a in ("x", "y", "z", "a", "b", "c")]


_SCALARS = (
    *_xyz("cmd"),
    "s",
    "alpha",
    "time_scale",
    "tau",
    "e",
    "phase_factor",
    *_xyz("v"),
    "divergence",
    *_xyz("lag"),
)
_DMP_VECTORS = ("dmp", "dmp_v", "g", "goal")
"""Each three doubles, as the arrays' bytes (``g``: the goal filter's offset from the target ``goal``)."""
_REPLY_INTS = ("tcount", "ccount", "io_word")
_ARM_VECTORS = (*_pose("pose"), *_pose("filt"), *_pose("enc"), *(f"j{i}" for i in range(1, 7)))
FIELDS = (
    tuple(n for n, _ in _HEAD)
    + _REPLY_INTS
    + _SCALARS
    + tuple(n for v in _DMP_VECTORS for n in _xyz(v))
    + _ARM_VECTORS
    + ("progress",)
)
"""The names of a decoded cycle record's values (:func:`decode_cycle`'s keys)."""
SLOT_STRUCT = struct.Struct(
    "<"
    + "".join(f for _, f in _HEAD)
    + "d" * len(_SCALARS)
    + "24s" * len(_DMP_VECTORS)
    + f"{codec.PACKET_SIZE}s"
)
"""A cycle record as the cycle packs it, in one call: the integers, the scalars, the DMP's vectors as the
arrays' bytes, and the reply's datagram whole (zeros: no reply)."""
SLOT = -(-SLOT_STRUCT.size // 8) * 8
"""Bytes of one cycle record (a whole number of doubles)."""
HEADER = struct.Struct("<QQIIII")  # the last u32 is reserved (keeps the slots on doubles)
VERSION = 2
CYCLE_SLOTS = 4096
"""Cycle records the ring holds (~29 s at 7.1 ms, ~14 s at 3.5 ms)."""
EVENT_SLOTS = 512
EVENT_SIZE = 2048
"""Bytes per event slot (an event is a few hundred; a longer one is cut, its text marked)."""
_EVENT_HEAD = struct.Struct("<qI")
_COUNT = struct.Struct("<Q")
CUT = b'..."cut"'
"""Ends an event cut to its slot (no longer valid JSON: the reader marks it)."""
NAN = math.nan
_NAN3 = np.full(3, NAN).tobytes()
_NO_REPLY = b""  # (struct pads it with zeros)
_HOLD = LimiterMode.HOLD
_pack = SLOT_STRUCT.pack_into
_pack_count = _COUNT.pack_into


def ring_size(cycle_slots: int = CYCLE_SLOTS, event_slots: int = EVENT_SLOTS) -> int:
    """Bytes of a ring buffer with these slots."""
    return HEADER.size + cycle_slots * SLOT + event_slots * EVENT_SIZE


class CycleRing:
    """The ring over ``buffer`` (a writable buffer of ``ring_size(...)`` bytes: a ``multiprocessing``
    RawArray shared with the generator, or a bytearray in one process). ``init``: format it (the creator);
    the other side attaches to the slots it finds there."""

    def __init__(
        self, buffer: Any, init: bool = False, cycle_slots: int = CYCLE_SLOTS, event_slots: int = EVENT_SLOTS
    ) -> None:
        self.buffer = memoryview(buffer).cast("B")
        if HEADER.size % 8 or len(self.buffer) % 8:
            raise ValueError("a run record ring is a whole number of doubles")
        if init:
            HEADER.pack_into(self.buffer, 0, 0, 0, cycle_slots, event_slots, VERSION, 0)
        _, _, self.cycle_slots, self.event_slots, version, _ = HEADER.unpack_from(self.buffer, 0)
        if version != VERSION or len(self.buffer) < ring_size(self.cycle_slots, self.event_slots):
            raise ValueError(f"not a run record ring of version {VERSION} ({len(self.buffer)} bytes)")
        self.cycles_at = HEADER.size
        self._events_at = HEADER.size + self.cycle_slots * SLOT
        self.written, self.events_written, *_ = HEADER.unpack_from(self.buffer, 0)
        self.taken = self.written  # the reader's position
        self.events_taken = self.events_written
        self.lost = 0
        """Records the reader found overwritten (it did not read for a whole ring)."""

    # -- the writer (the cycle) -----------------------------------------------------------------------------
    def put_event(self, cycle: int, payload: bytes) -> None:
        """Write one event (its JSON) stamped with ``cycle``; one longer than a slot is cut and marked."""
        room = EVENT_SIZE - _EVENT_HEAD.size
        if len(payload) > room:
            payload = payload[: room - len(CUT)] + CUT
        k = self.events_written
        at = self._events_at + (k % self.event_slots) * EVENT_SIZE
        _EVENT_HEAD.pack_into(self.buffer, at, cycle, len(payload))
        self.buffer[at + _EVENT_HEAD.size : at + _EVENT_HEAD.size + len(payload)] = payload
        self.events_written = k = k + 1
        _COUNT.pack_into(self.buffer, 8, k)

    # -- the reader (the daemon) ----------------------------------------------------------------------------
    def take(self) -> tuple[list[tuple[Any, ...]], list[tuple[int, bytes]]]:
        """The cycle records and events (cycle, JSON bytes) written since the last ``take``, oldest first;
        records overwritten before they were read are skipped and counted in ``lost``."""
        buf = self.buffer
        cycles = self._take(0, self.cycle_slots, lambda k: self._cycle(buf, k))
        events = self._take(8, self.event_slots, self._event)
        return cycles, events

    def _cycle(self, buf: memoryview, k: int) -> tuple[Any, ...]:
        return SLOT_STRUCT.unpack_from(buf, HEADER.size + (k % self.cycle_slots) * SLOT)

    def _event(self, k: int) -> tuple[int, bytes]:
        at = self._events_at + (k % self.event_slots) * EVENT_SIZE
        cycle, n = _EVENT_HEAD.unpack_from(self.buffer, at)
        start = at + _EVENT_HEAD.size
        return cycle, bytes(self.buffer[start : start + min(n, EVENT_SIZE - _EVENT_HEAD.size)])

    def _take(self, offset: int, slots: int, read: Callable[[int], Any]) -> list[Any]:
        attr = "taken" if offset == 0 else "events_taken"
        start = getattr(self, attr)
        end = _COUNT.unpack_from(self.buffer, offset)[0]
        if end < start:  # a ring formatted anew (a new generator): start over
            start = 0
        first = max(start, end - slots + 1)
        out = [read(k) for k in range(first, end)]
        after = _COUNT.unpack_from(self.buffer, offset)[0]
        safe = after - slots + 1  # slots from here on may have been rewritten while they were copied
        if first < safe:
            out = out[safe - first :]
            first = safe
        if offset == 0:
            self.lost += first - start
        setattr(self, attr, end)
        return out


class Recording:
    """The cycle's side of the run record, a part of :class:`dmpd.generator.loop.GeneratorLoop` (its state is
    the loop's): one fixed-size record per cycle into the ring, and the events (``_record_event``).

    May touch: its own state (the ring, the cached run ids) only; it reads the rest of the loop."""

    def _init_recording(self, ring: CycleRing | None) -> None:
        self.ring = ring
        self._rec_plan: Any = None  # the plan (and the last one) whose run id bytes are cached
        self._rec_run = b""
        self._rec_last: Any = None
        self._rec_last_run = b""
        self._rec_mode: Any = None
        self._rec_mode_index = 0
        self._rec_dmp_mode = False  # the mode is one where a DMP may run (PLAYING, SETTLING)
        self._rec_gain = self.config.generator.phase_stop_gain
        self._rec_integ: Any = None  # the integrator whose motion's alpha is cached
        self._rec_alpha = NAN
        self._rec_coupling: Any = None  # the coupling (with the integrator) whose vectors are cached
        self._rec_vectors: tuple[Any, ...] = ()
        # the replies the backend read but did not return, a list it keeps (cleared in place): looked up once
        self._rec_superseded: list[Any] | None = getattr(self.backend, "superseded", None)

    def _recording_failed(self, error: Exception) -> None:
        """The cycle's record raised (a reply of an unexpected shape, say): stop recording, say so."""
        self.ring = None
        self.publish_event("error", f"run record: stopped recording ({type(error).__name__}: {error})")

    def _record_event(self, payload: bytes) -> None:
        ring = self.ring
        if ring is not None:
            ring.put_event(self.cycle_index, payload)

    def _record_cycle(self, woke: int, late: int, compute: int, sent: Any, reply: Any, missed: int) -> None:
        """This cycle's record (see the module docstring), one ``pack_into``. ``sent``: the command that went
        out, or None; ``reply``: this cycle's reply, or None."""
        ring = self.ring
        assert ring is not None
        extra = self._rec_superseded
        if extra:
            for old in extra:
                self._record_reply(ring, woke, old)
        plan = self.plan
        if plan is not self._rec_plan:
            self._rec_plan = plan
            self._rec_run = plan.run_id.encode()[:RUN_ID_BYTES] if plan is not None else b""
        last = self._last_plan
        if last is not self._rec_last:
            self._rec_last = last
            self._rec_last_run = last.run_id.encode()[:RUN_ID_BYTES] if last is not None else b""
        lim, fb = self.limiter, self.feedback
        mode = self.mode
        if mode is not self._rec_mode:  # (an Enum's hash and value are Python code: once per change)
            self._rec_mode = mode
            self._rec_mode_index = MODES.index(mode.value)
            self._rec_dmp_mode = mode is Mode.PLAYING or mode is Mode.SETTLING
        flags = (
            (FLAG_SENT if sent is not None else 0)
            | (FLAG_LIMITED if lim.limited else 0)
            | (FLAG_LANDING if self._landing else 0)
            | (FLAG_AT_REST if lim.mode is _HOLD else 0)  # (lim.at_rest, without a property's call)
            | (FLAG_BLIND_STOP if self._blind_stop else 0)
        )
        c = sent if sent is not None else _NO_COMMAND
        integ = self.integ
        if integ is not None and self._rec_dmp_mode:
            coupling = self.coupling
            flags |= FLAG_DMP
            if integ is not self._rec_integ or coupling is not self._rec_coupling:
                if integ is not self._rec_integ:  # the phase's rate: the writer works out the progress from s
                    played = plan if plan is not None else last
                    self._rec_alpha = played.motion.alpha if played is not None else NAN
                self._rec_integ, self._rec_coupling = integ, coupling
                # the DMP's vectors: arrays the integrator and the coupling hold for their lifetime and
                # write in place (the goal filter's offset: g = target + offset)
                target, offset = integ.goal_state
                moving = (coupling.x, coupling.v) if coupling is not None else (integ.x, integ.xd)
                self._rec_vectors = (*moving, offset, target)
            if coupling is not None:
                flags |= FLAG_COUPLING
                r, tau = coupling.time_scale, coupling.tau
            else:
                r, tau = 1.0, integ.tau
            x, xd, offset, target = self._rec_vectors
            # (tobytes: one copy into a bytes object, which pack_into copies on; cheaper than a slice
            # assignment into the ring, which builds a memoryview per vector)
            x, xd, offset, target = x.tobytes(), xd.tobytes(), offset.tobytes(), target.tobytes()
            e = self.tracking_error
            s, alpha, factor = integ.s, self._rec_alpha, 1.0 / (1.0 + self._rec_gain * e * e)
        else:
            x = xd = offset = target = _NAN3
            s = alpha = r = tau = e = factor = NAN
        if reply is not None:
            flags |= FLAG_REPLY
            alarm = reply.alarm
            datagram, arrival = reply.datagram, reply.arrival_ns
            number = 0 if alarm is None else max(1, alarm.number)
        else:
            datagram, arrival, number = _NO_REPLY, 0, 0
        v, lag = lim.velocity, fb.lag
        k = ring.written
        buf = ring.buffer
        _pack(
            buf,
            ring.cycles_at + (k % ring.cycle_slots) * SLOT,
            self.cycle_index,
            woke,
            late,
            compute,
            arrival,
            self._rec_mode_index,
            flags,
            missed,
            len(self.obstacles),
            self.arm_io.age,
            number,
            self._rec_run,
            self._rec_last_run,
            c[0],
            c[1],
            c[2],
            s,
            alpha,
            r,
            tau,
            e,
            factor,
            v[0],
            v[1],
            v[2],
            fb.divergence,
            lag[0],
            lag[1],
            lag[2],
            x,
            xd,
            offset,
            target,
            datagram,
        )
        ring.written = k = k + 1  # the record is published once whole (see CycleRing)
        _pack_count(buf, 0, k)

    def _record_stop(self, woke: int, late: int, sent: bool) -> None:
        """A record of a cycle of ``abort``'s stop ramp (``sent``: a packet of it went out; False: the ramp
        is over), where nothing but the ramp runs (no reply is read). Never raises: recording just ends."""
        if self.ring is None:
            return
        self.cycle_index += 1
        try:
            self._record_cycle(woke, late, 0, self.limiter.position if sent else None, None, 0)
        except Exception:
            self.ring = None

    def _record_reply(self, ring: CycleRing, woke: int, reply: Any) -> None:
        """A record of a reply the loop read but did not use (``FLAG_EXTRA``)."""
        k = ring.written
        alarm = reply.alarm
        _pack(
            ring.buffer,
            ring.cycles_at + (k % ring.cycle_slots) * SLOT,
            self.cycle_index,
            woke,
            0,
            0,
            reply.arrival_ns,
            self._rec_mode_index,
            FLAG_EXTRA | FLAG_REPLY,
            0,
            0,
            -1,
            0 if alarm is None else max(1, alarm.number),
            self._rec_run,
            self._rec_last_run,
            *_NO_SCALARS,
            _NAN3,
            _NAN3,
            _NAN3,
            _NAN3,
            reply.datagram,
        )
        ring.written = k = k + 1
        _pack_count(ring.buffer, 0, k)


_NO_COMMAND = (NAN, NAN, NAN)
_NO_SCALARS = (NAN,) * len(_SCALARS)
_PARSER = MxtSession()
"""Decodes a recorded reply as the backends decode it (the alarm number is recorded apart: the text of a
controller's alarm comes as an event)."""
_N_HEAD = len(_HEAD)
_HEAD_NAMES = tuple(n for n, _ in _HEAD)
_DMP_NAMES = tuple(n for v in _DMP_VECTORS for n in _xyz(v))
_DMP_DOUBLES = struct.Struct(f"<{len(_DMP_NAMES)}d")
_NO_ARM = {**dict.fromkeys(_REPLY_INTS, 0), **dict.fromkeys(_ARM_VECTORS, NAN)}


def decode_cycle(values: tuple[Any, ...], reply: bool = True) -> dict[str, Any]:
    """A cycle record (as :meth:`CycleRing.take` returns it) as a dict by ``FIELDS``: run ids as text, the
    mode by name, ``g_*`` the filtered goal, ``progress`` from ``s`` and ``alpha``, and (``reply``; else
    later by :func:`decode_reply`) the reply's fields."""
    n_scalars = _N_HEAD + len(_SCALARS)
    out = dict(zip(_HEAD_NAMES, values[:_N_HEAD], strict=True))
    out.update(zip(_SCALARS, values[_N_HEAD:n_scalars], strict=True))
    out.update(zip(_DMP_NAMES, _DMP_DOUBLES.unpack(b"".join(values[n_scalars:-1])), strict=True))
    for a in "xyz":
        out[f"g_{a}"] += out[f"goal_{a}"]
    flags, s = out["flags"], out["s"]  # the integrator's progress, -ln(s) / alpha clipped to [0, 1]
    out["progress"] = min(1.0, -math.log(s) / out["alpha"]) if flags & FLAG_DMP and s > 0 else NAN
    out["run"] = out["run"].rstrip(b"\0").decode(errors="replace")
    out["last_run"] = out["last_run"].rstrip(b"\0").decode(errors="replace")
    out["mode"] = MODES[out["mode"]] if out["mode"] < len(MODES) else "?"
    if reply:
        decode_reply(values, out)
    return out


def decode_reply(values: tuple[Any, ...], out: dict[str, Any]) -> None:
    """Add to ``out`` (``values`` decoded without its reply) the reply's fields, decoded from its datagram by
    the backends' own parser (the writer's most costly step, ~30 us: only for the records it writes); NaN
    and 0 where the cycle had no reply, or one whose backend gave no datagram."""
    out.update(_NO_ARM)
    datagram = values[-1]
    if out["flags"] & FLAG_REPLY and any(datagram):
        try:
            state = _PARSER.parse(datagram)
        except codec.CodecError:
            return
        out["tcount"], out["ccount"], out["io_word"] = state.tcount, state.ccount, state.io_word
        arm = (*state.pose.tolist(), *state.filtered_pose.tolist(), *state.feedback_pose.tolist())
        out.update(zip(_ARM_VECTORS, (*arm, *state.joints.tolist()), strict=True))
