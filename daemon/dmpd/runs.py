"""Run records: what the arm did in every play, one MCAP file per run under the state directory.

The generator's cycle hands each cycle's record and its events to a ring in shared memory
(:mod:`dmpd.generator.record`); :class:`RunWriter`, in the daemon, takes them a few times a second and writes
them to the run's file, so no file, JSON or compression ever runs in the hard-timed cycle. MCAP is the
default format of ``ros2 bag`` and what Foxglove opens; every channel is JSON with a JSON schema, so both show
it without a plugin (docs/foxglove_layout.json is a layout for it). The topics (``TOPICS``):

- ``/command``: every command sent (cycle, time, position), one message per packet that carried a MOVE;
- ``/reply``: every controller reply (command monitor, filtered and encoder poses, joints, TCount, CCount,
  the I/O word, the alarm number, which packet it answers), also one that arrived with a newer one in the
  same cycle and was not used (``used`` false);
- ``/dmp``: the DMP's state (phase s, progress, time scale r, tau and tau / r, its position and velocity,
  the goal filter's goal and its target) while a DMP runs;
- ``/limiter``: whether the limiter changed the DMP's state, the landing, the blind stop, its velocity;
- ``/phase_stopping``: the phase stopping error e and the factor 1 / (1 + a_e e^2) the DMP's time ran at;
- ``/tracking``: the divergence of each reply from the healthy-arm model, the arm's lag behind it and the
  model's prediction of the encoders;
- ``/cycle``: the mode, lateness, compute, missed cycles and the obstacles in force;
- ``/events``: the generator's and the daemon's events in order, each with ``process`` (``generator`` or
  ``daemon``: which process said it), its ``cycle`` and ``time``. The generator's: mode changes with the
  current goal, accepted puts (goal, tau, obstacles: the generator takes those puts itself), refusals, faults,
  the messages to the daemon (the end of the run with its outcome). The daemon's: every event it publishes
  that names the run (``run_id``) or that it publishes while the run's file is open: the play handed to the
  generator (who asked, the plan id, goal, tau, the expected duration), the play confirmed (replacing or
  queued after which run), a stop asked, a play of another run (a replacement, a queued one, a refusal), the
  run's end as the daemon reports it; a play's own events said before its first cycle (its hand-over) open
  its file;
- ``/arm/pose``, ``/command/pose``, ``/dmp/pose``: ``foxglove.PoseInFrame`` in frame ``base`` (the 3-D
  panel draws them).

The run's motion document is an attachment (``motion.json``) and its summary a metadata record (``run``).
A run's file begins with the cycle its plan started and ends once it ended and the arm is at rest (a stop
ramp after a stop or a fault belongs to it), or after ``TAIL`` s. Beside each file a small JSON
(``<file>.json``: run id, motion, start, duration, outcome, counts) is written atomically when the run starts
and when it ends, so a listing never opens the records.

Crash or kill: every drain ends an MCAP chunk and flushes the file, so a daemon killed mid-run leaves a file
readable up to the last drain (:func:`read_run` reads it with ``complete`` false) and its sidecar still says
``recording``; the next start of dmpd marks such runs ``interrupted`` (:func:`recover`). A generator that
dies ends its run as ``interrupted`` with the reason. Other runs' files are never opened for writing again.

Clocks: a cycle record's time is the loop's CLOCK_MONOTONIC at the cycle's wake-up; the daemon stamps each of
its events with its own CLOCK_MONOTONIC as it says it (:class:`DaemonEvent`, :meth:`RunWriter.note`): the
same clock (one machine, the generator a child process). The writer puts a daemon event before the first
cycle that woke after it, and a generator event (said during a cycle's work) just before that cycle's
record, at the time it was said: its own ``time`` (CLOCK_REALTIME) less CLOCK_REALTIME - CLOCK_MONOTONIC,
kept within its cycle's work; a daemon event said in that work before it comes before it (a stop asked,
then the generator's mode change to STOPPING). Every message's log time is that monotonic time plus the
offset onto Unix time (CLOCK_REALTIME - CLOCK_MONOTONIC, read together once, when the file opens), so all
channels share one time line, and an event's log time is the Unix time it was said (its ``time``, what the
bus carried). A drain places only the cycles that woke before it began taking the daemon's events (the
rest wait for the next drain), so no daemon event said before a cycle comes after it. A run's file, once
the run has ended and the arm is at rest, waits for the daemon's report of the end (``END_REPORT_WAIT`` s
of cycles at most) and ends with it; a run whose arm comes to rest after the report (a stop ramp) ends at
rest, as before.

A refused play (:class:`Refusal`, :meth:`RunWriter.refused`): a play request that parsed and names a motion
in the library, refused before anything moved (its plan is not feasible, another run plays and neither
replace nor queue was asked, its deadline passed, FAULT, the generator is not running or refuses it), leaves
a short record: the daemon's events for it (its hand-over, if it got that far, and the refusal), the request
and the plan's summary (the dry run's feasibility, reason, duration and first failure, with its pose) as
metadata records ``request`` and ``plan``, the motion document attached, and a sidecar with outcome
``refused`` and the ``reason``. A request that is not a play (a malformed document, a motion not in the
library, a dry run) leaves none: the requester's error is in the reply.

Retention: the newest ``runs.keep`` runs (refused plays included) are kept; older ones are deleted when a
run ends or a refused play is recorded (as the live recordings of teaches are, ``teach.keep_recordings``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from dmpd.files import atomic_write
from dmpd.generator import record as rec
from dmpd.generator.record import CycleRing, decode_cycle, decode_reply

log = logging.getLogger("dmpd")

TAIL = 10.0
"""Seconds of cycles a run's file keeps after its end at most, waiting for the arm to come to rest."""
RUN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,127}")
"""What a run id (and so a file name) may be."""
OUTCOMES = ("recording", "finished", "stopped", "fault", "interrupted", "refused")
END_REPORT_WAIT = 1.0
"""Seconds of cycles a run's file, its run ended and the arm at rest, waits for the daemon's report of the
end before it closes without it."""
HELD_RUNS = 16
"""Runs whose daemon events said before their first cycle are kept (a queued play's hand-over, say)."""
PROFILE = "dmpd-run"


def _vec(*names: str) -> dict[str, Any]:
    return {"type": "object", "properties": {n: {"type": ["number", "null"]} for n in names}}


XYZ = _vec("x", "y", "z")
POSE = _vec("x", "y", "z", "a", "b", "c")
_NUM = {"type": ["number", "null"]}
_INT = {"type": ["integer", "null"]}
_BOOL = {"type": "boolean"}
_STR = {"type": ["string", "null"]}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_POSE_IN_FRAME = {
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "pose": {
            "type": "object",
            "properties": {"position": XYZ, "orientation": _vec("x", "y", "z", "w")},
        },
    },
}


def _object(**props: Any) -> dict[str, Any]:
    return {"type": "object", "properties": props}


TOPICS: dict[str, tuple[str, dict[str, Any]]] = {
    "/command": ("dmpd.Command", _object(cycle=_INT, t=_NUM, position=XYZ, missed=_INT)),
    "/reply": (
        "dmpd.Reply",
        _object(
            cycle=_INT,
            arrival=_NUM,
            age=_INT,
            used=_BOOL,
            command_monitor=POSE,
            filtered=POSE,
            encoders=POSE,
            joints={"type": "array", "items": _NUM},
            tcount=_INT,
            ccount=_INT,
            io_word=_INT,
            alarm=_INT,
        ),
    ),
    "/dmp": (
        "dmpd.DmpState",
        _object(
            cycle=_INT,
            s=_NUM,
            progress=_NUM,
            time_scale=_NUM,
            tau=_NUM,
            tau_eff=_NUM,
            position=XYZ,
            velocity=XYZ,
            goal=XYZ,
            goal_target=XYZ,
        ),
    ),
    "/limiter": (
        "dmpd.Limiter",
        _object(cycle=_INT, limited=_BOOL, landing=_BOOL, at_rest=_BOOL, blind_stop=_BOOL, velocity=XYZ),
    ),
    "/phase_stopping": ("dmpd.PhaseStopping", _object(cycle=_INT, error=_NUM, factor=_NUM)),
    "/tracking": (
        "dmpd.Tracking",
        _object(cycle=_INT, divergence=_NUM, lag=XYZ, lag_norm=_NUM, prediction=XYZ),
    ),
    "/cycle": (
        "dmpd.Cycle",
        _object(
            cycle=_INT,
            mode=_STR,
            late_us=_NUM,
            compute_us=_NUM,
            missed=_INT,
            obstacles=_INT,
            sent=_BOOL,
            reply=_BOOL,
        ),
    ),
    "/events": (
        "dmpd.Event",
        _object(
            level=_STR,
            source=_STR,
            process=_STR,
            message=_STR,
            time=_NUM,
            run_id=_STR,
            cycle=_INT,
            cut=_BOOL,
        ),
    ),
    "/arm/pose": ("foxglove.PoseInFrame", _POSE_IN_FRAME),
    "/command/pose": ("foxglove.PoseInFrame", _POSE_IN_FRAME),
    "/dmp/pose": ("foxglove.PoseInFrame", _POSE_IN_FRAME),
}
"""Topic -> (schema name, JSON schema) of every channel of a run record."""


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


def _xyz(r: dict[str, Any], name: str) -> dict[str, float | None]:
    return {a: _finite(r[f"{name}_{a}"]) for a in "xyz"}


def _pose(r: dict[str, Any], name: str) -> dict[str, float | None]:
    return {a: _finite(r[f"{name}_{a}"]) for a in ("x", "y", "z", "a", "b", "c")}


def _pose_in_frame(t_ns: int, x: float, y: float, z: float) -> dict[str, Any]:
    return {
        "timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000},
        "frame_id": "base",
        "pose": {
            "position": {"x": x, "y": y, "z": z},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        },
    }


def _dumps(doc: Any) -> bytes:
    return json.dumps(doc, allow_nan=False, separators=(",", ":")).encode()


@dataclass(frozen=True)
class DaemonEvent:
    """One event the daemon published: ``doc`` is its document (``dmpd.bus.payloads.event``: level, source,
    message, time, ...), ``monotonic_ns`` the daemon's CLOCK_MONOTONIC when it said it (the clock of the
    generator's cycles)."""

    monotonic_ns: int
    doc: dict[str, Any]

    @property
    def run_id(self) -> str | None:
        run_id = self.doc.get("run_id")
        return run_id if isinstance(run_id, str) and run_id else None

    @property
    def ends_run(self) -> bool:
        """The daemon's report that its run ended (``finished``)."""
        return bool(self.doc.get("finished"))


@dataclass(frozen=True)
class Refusal:
    """A play refused before anything moved, for its short record (see the module docstring): its run id,
    the motion document, the request as the daemon read it, the reason, the plan's summary if planned."""

    run_id: str
    motion: dict[str, Any]
    request: dict[str, Any]
    reason: str
    plan: dict[str, Any] | None = None


@dataclass
class _Open:
    """The run being written."""

    run_id: str
    path: Path
    meta: dict[str, Any]
    fp: IO[bytes]
    writer: Writer
    channels: dict[str, int]
    offset_ns: int  # loop clock -> Unix time
    first_t_ns: int
    last_t_ns: int = 0
    ended_at: int | None = None  # loop clock ns of the Finished message
    counts: dict[str, int] = field(default_factory=dict)
    sequence: int = 0
    end_reported: bool = False  # the daemon's report of the run's end is in the file
    resting: bool = False  # the run ended and the arm is at rest: only the daemon's report is awaited


class RunWriter:
    """Writes the runs the generator's ring carries into ``root`` (see the module docstring); ``keep``:
    runs kept. ``daemon_events``: the daemon hands its events to :meth:`note` and the ring's cycles are on its
    CLOCK_MONOTONIC (a generator process); without it (a loop in-process on a virtual clock) no daemon event
    is placed and a run's file does not wait for the daemon's report of its end. Thread-safe: ``drain`` and
    ``refused`` run in a worker thread, the rest on the daemon's loop (``note`` never waits for a drain)."""

    def __init__(
        self,
        root: Path,
        keep: int,
        on_closed: Callable[[dict[str, Any]], None] | None = None,
        daemon_events: bool = False,
    ) -> None:
        self.root = root
        self.keep = keep
        self.on_closed = on_closed
        """Called (in the writer's thread) with a run's sidecar once its file is complete."""
        self.daemon_events = daemon_events
        self.ring: CycleRing | None = None
        self.current: _Open | None = None
        self.lost = 0
        self.error: str | None = None  # the last write error (a full disk): said once, recording goes on
        self._plans: dict[str, dict[str, Any]] = {}  # run id -> what the daemon asked (motion, goal, tau)
        self._recent: deque[tuple[int, bytes]] = deque(maxlen=64)  # events not in a run yet
        self._lock = threading.Lock()
        # the daemon's events: said (note), taken by a drain (due: waiting for a later cycle), and those of a
        # run whose file is not open yet (held: its hand-over while another run plays)
        self._said: deque[DaemonEvent] = deque(maxlen=1024)
        self._said_lock = threading.Lock()  # (held for an append or a swap only: never by a file's write)
        self._cut_ns = 0  # when the last drain took the daemon's events
        # CLOCK_REALTIME - CLOCK_MONOTONIC then (a generator event's "time" onto the cycles' clock)
        self._realtime_offset = 0
        self._due: deque[DaemonEvent] = deque()
        self._held: dict[str, list[tuple[DaemonEvent, int | None]]] = {}
        self._filed: deque[str] = deque(maxlen=64)  # runs that have a file (their later events: not held)
        # what a drain took but left for the next one (cycles that woke after it began, their events)
        self._later_cycles: list[tuple[Any, ...]] = []
        self._later_events: list[tuple[int, bytes]] = []

    # -- the daemon's side ----------------------------------------------------------------------------------
    def attach(self, ring: CycleRing | None) -> None:
        """Take records from ``ring`` (a new generator's) from now on."""
        with self._lock:
            self.ring = ring
            self._recent.clear()
            self._later_cycles, self._later_events = [], []

    def expect(self, plan: dict[str, Any]) -> None:
        """The daemon hands the generator ``plan``: keep its motion and request for the run's file."""
        run_id = plan.get("run_id")
        if isinstance(run_id, str):
            with self._lock:
                self._plans[run_id] = plan
                while len(self._plans) > 16:
                    self._plans.pop(next(iter(self._plans)))

    def note(self, event: DaemonEvent) -> None:
        """The daemon published ``event``: into the file of the run it names or of the run being recorded
        (placed by its time among the cycles at the next drain)."""
        if not self.daemon_events:
            return
        with self._said_lock:
            if event.monotonic_ns < self._cut_ns:  # stamped before a drain began, handed in after: placed at
                # that drain's start (microseconds later), never behind a cycle the drain wrote
                event = dataclasses.replace(event, monotonic_ns=self._cut_ns)
            self._said.append(event)

    def detach(self, why: str) -> None:
        """The generator is gone (``why``): what its ring still holds is written, the open run ends as
        interrupted."""
        self.drain(final=True)
        with self._lock:
            self.ring = None
            if self.current is not None:
                self._close("interrupted", {"why": why})

    # -- draining -------------------------------------------------------------------------------------------
    def drain(self, final: bool = False) -> None:
        """Write what the ring holds that is new (called a few times a second, off the daemon's loop);
        ``final``: the generator is gone, everything taken is written now."""
        with self._lock:
            ring = self.ring
            if ring is None:
                return
            cut = None
            if self.daemon_events:
                with self._said_lock:  # every daemon event said before ``cut`` is in _due from here on
                    cut = self._cut_ns = time.monotonic_ns()
                    self._realtime_offset = time.time_ns() - cut
                    self._due.extend(self._said)
                    self._said.clear()
            cycles, events = ring.take()
            self.lost = ring.lost
            cycles, events = self._later_cycles + cycles, self._later_events + events
            self._later_cycles, self._later_events = [], []
            if not final:
                cycles, events = self._defer(cycles, events, cut)
            try:
                self._dispatch(cycles, events, final)
                if self.current is not None:
                    self.current.writer.flush()  # a chunk per drain: a kill loses at most one drain
            except OSError as e:
                if self.error is None:
                    log.error("run record: cannot write (%s); the run goes on unrecorded", e)
                self.error = str(e)
                self._abandon()

    def _defer(
        self, cycles: list[tuple[Any, ...]], events: list[tuple[int, bytes]], cut: int | None
    ) -> tuple[list[tuple[Any, ...]], list[tuple[int, bytes]]]:
        """Keep for the next drain the cycles that woke at or after ``cut`` (a daemon event said since may
        come before them) and the events said in the work of a cycle not placed now (its record is not in
        the ring yet, or deferred): those are placed just before their cycle's record."""
        # (a cycle record's tuple begins with its cycle number and its wake-up time: SLOT_STRUCT)
        n = len(cycles)
        if cut is not None:
            n = next((i for i, values in enumerate(cycles) if values[1] >= cut), n)
        self._later_cycles = cycles[n:]
        placed = cycles[:n]
        last = placed[-1][0] if placed else None
        k = 0 if last is None else next((i for i, (c, _) in enumerate(events) if c + 1 > last), len(events))
        self._later_events = events[k:]
        return placed, events[:k]

    def _dispatch(self, cycles: list[tuple[Any, ...]], events: list[tuple[int, bytes]], final: bool) -> None:
        pending = deque(events)
        for i, values in enumerate(cycles):
            r = decode_cycle(values, reply=False)  # (the reply's fields: only for a record written)
            cycle = r["cycle"]
            run = r["run"]
            self._place_daemon_events(r["t_ns"], cycle - 1)
            cur = self.current
            if cur is not None and cur.resting and cur.end_reported:  # at rest, the report in: ends here
                self._close(self._outcome(cur), {})
                cur = None
            if run and (cur is None or cur.run_id != run):
                if cur is not None:
                    self._close(self._outcome(cur), {})
                self._open(r, pending)
                cur = self.current
            while pending and pending[0][0] < cycle:  # an event said in the cycle before this record's end
                c, payload = pending.popleft()
                t = r["t_ns"]
                if self.daemon_events:  # when in the cycle's work: the daemon's words said before it first
                    upto = cycles[i + 1][1] if i + 1 < len(cycles) else self._cut_ns
                    t = self._said_in(payload, t, max(t, upto))
                    self._place_daemon_events(t, cycle)
                    cur = self.current
                self._event(c, payload, t_ns=t)
            if cur is None:
                continue
            if run == "" and r["last_run"] != cur.run_id:  # another run ended since: not this one's tail
                self._close(self._outcome(cur), {})
                continue
            decode_reply(values, r)
            self._cycle(cur, r)
            if cur.ended_at is not None and not run and self._at_rest(r):
                if self._end_reported(cur, r):
                    self._close(self._outcome(cur), {})
                else:  # at rest: closed once the daemon's report of the end is placed, before the next cycle
                    cur.resting = True
            elif cur.ended_at is not None and r["t_ns"] - cur.ended_at > TAIL * 1e9:
                self._close(self._outcome(cur), {"tail": f"not at rest {TAIL:g} s after its end"})
        while pending:  # (final: an event whose cycle's record never came)
            self._event(*pending.popleft())
        if final:
            last = cycles[-1][0] if cycles else None
            self._place_daemon_events(None, last)

    def _said_in(self, payload: bytes, lo: int, hi: int) -> int:
        """When a generator event was said, on CLOCK_MONOTONIC: its own ``time`` (CLOCK_REALTIME, the same
        machine's) less the clocks' offset, within its cycle's work (from ``lo``, its wake-up, to ``hi``)."""
        try:
            said = json.loads(payload).get("time")
        except (ValueError, AttributeError):
            return lo
        if not isinstance(said, int | float) or not math.isfinite(said):
            return lo
        return min(max(round(said * 1e9) - self._realtime_offset, lo), hi)

    def _end_reported(self, cur: _Open, r: dict[str, Any]) -> bool:
        """Whether the file may close: the daemon's report of the end is in it, or it is not coming."""
        if not self.daemon_events or cur.end_reported or cur.ended_at is None:
            return True
        return r["t_ns"] - cur.ended_at > END_REPORT_WAIT * 1e9

    def _place_daemon_events(self, before_ns: int | None, cycle: int | None) -> None:
        """Write the daemon's events said before ``before_ns`` (None: all taken), in ``cycle``'s period."""
        due = self._due
        while due and (before_ns is None or due[0].monotonic_ns < before_ns):
            self._daemon_event(due.popleft(), cycle)

    def _daemon_event(self, e: DaemonEvent, cycle: int | None) -> None:
        cur = self.current
        run_id = e.run_id
        if cur is not None:
            self._put(cur, "/events", e.monotonic_ns, {**e.doc, "process": "daemon", "cycle": cycle})
            if e.ends_run and run_id == cur.run_id:
                cur.end_reported = True
        if run_id is not None and (cur is None or run_id != cur.run_id) and run_id not in self._filed:
            held = self._held.setdefault(run_id, [])
            if len(held) < 64:
                held.append((e, cycle))
            while len(self._held) > HELD_RUNS:
                self._held.pop(next(iter(self._held)))

    @staticmethod
    def _at_rest(r: dict[str, Any]) -> bool:
        flags = r["flags"]
        if r["mode"] == "FAULT":
            return not flags & rec.FLAG_BLIND_STOP
        return r["mode"] in ("IDLE", "HOLD") and bool(flags & rec.FLAG_AT_REST)

    def _outcome(self, cur: _Open) -> str:
        return cur.meta.get("outcome_seen") or "interrupted"

    # -- one file -------------------------------------------------------------------------------------------
    def _new_file(self, run_id: str, now: float) -> tuple[Path, IO[bytes], Writer, dict[str, int]]:
        safe = run_id if RUN_ID.fullmatch(run_id) else re.sub(r"[^A-Za-z0-9_.\-]", "_", run_id)[:128] or "run"
        self.root.mkdir(parents=True, exist_ok=True)
        path = self.root / f"{time.strftime('%Y%m%d-%H%M%S', time.localtime(now))}-{safe}.mcap"
        fp = open(path, "wb")  # noqa: SIM115 (closed by _close, or by refused)
        writer = Writer(fp, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library="dmpd")
        channels = {}
        for topic, (name, schema) in TOPICS.items():
            sid = writer.register_schema(name=name, encoding="jsonschema", data=_dumps(schema))
            channels[topic] = writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self._filed.append(run_id)
        return path, fp, writer, channels

    def _open(self, r: dict[str, Any], pending: deque[tuple[int, bytes]]) -> None:
        run_id = r["run"]
        now = time.time()
        plan = self._plans.pop(run_id, {})
        motion = plan.get("motion") if isinstance(plan.get("motion"), dict) else None
        path, fp, writer, channels = self._new_file(run_id, now)
        meta: dict[str, Any] = {
            "run_id": run_id,
            "motion": (motion or {}).get("name"),
            "start": now,
            "duration": 0.0,
            "outcome": "recording",
            "file": path.name,
            "requested": {k: plan.get(k) for k in ("goal", "tau", "start", "queue") if k in plan},
        }
        # the loop's clock onto Unix time: CLOCK_MONOTONIC's offset now (a generator process's cycles); a loop
        # on a virtual clock (no daemon) has its first record begin now
        offset = time.time_ns() - (time.monotonic_ns() if self.daemon_events else r["t_ns"])
        if motion is not None:
            writer.add_attachment(
                now_ns := time.time_ns(), now_ns, "motion.json", "application/json", _dumps(motion)
            )
        self.current = _Open(run_id, path, meta, fp, writer, channels, offset, r["t_ns"], r["t_ns"])
        for e, cycle in self._held.pop(
            run_id, []
        ):  # the daemon's words on it before it began (its hand-over)
            self._put(self.current, "/events", e.monotonic_ns, {**e.doc, "process": "daemon", "cycle": cycle})
        for c, payload in list(self._recent):  # what was said as it began (the play's mode change)
            if c >= r["cycle"] - 1:
                self._event(c, payload)
        self._recent.clear()
        self._sidecar(self.current)
        log.info("run record: %s", path)

    def _put(self, cur: _Open, topic: str, t_ns: int, doc: dict[str, Any]) -> None:
        t = t_ns + cur.offset_ns
        cur.sequence += 1
        cur.writer.add_message(
            cur.channels[topic], log_time=t, data=_dumps(doc), publish_time=t, sequence=cur.sequence
        )
        cur.counts[topic] = cur.counts.get(topic, 0) + 1

    def _cycle(self, cur: _Open, r: dict[str, Any]) -> None:
        t, cycle, flags = r["t_ns"], r["cycle"], r["flags"]
        put = self._put
        if flags & rec.FLAG_EXTRA:  # a reply the loop read with a newer one: the reply only
            put(cur, "/reply", t, self._reply_doc(r, used=False))
            return
        cur.last_t_ns = t
        sent, reply, dmp = flags & rec.FLAG_SENT, flags & rec.FLAG_REPLY, flags & rec.FLAG_DMP
        put(
            cur,
            "/cycle",
            t,
            {
                "cycle": cycle,
                "mode": r["mode"],
                "late_us": r["late_ns"] / 1e3,
                "compute_us": r["compute_ns"] / 1e3,
                "missed": r["missed"],
                "obstacles": r["obstacles"],
                "sent": bool(sent),
                "reply": bool(reply),
            },
        )
        if sent:
            pos = _xyz(r, "cmd")
            put(cur, "/command", t, {"cycle": cycle, "t": t / 1e9, "position": pos, "missed": r["missed"]})
            put(
                cur, "/command/pose", t, _pose_in_frame(t + cur.offset_ns, r["cmd_x"], r["cmd_y"], r["cmd_z"])
            )
        if reply:
            put(cur, "/reply", t, self._reply_doc(r, used=True))
            lag = _xyz(r, "lag")
            prediction = {a: _finite(r[f"enc_{a}"] + r[f"lag_{a}"]) for a in "xyz"}
            norm = math.sqrt(sum((v or 0.0) ** 2 for v in lag.values()))
            put(
                cur,
                "/tracking",
                t,
                {
                    "cycle": cycle,
                    "divergence": _finite(r["divergence"]),
                    "lag": lag,
                    "lag_norm": norm,
                    "prediction": prediction,
                },
            )
            put(cur, "/arm/pose", t, _pose_in_frame(t + cur.offset_ns, r["enc_x"], r["enc_y"], r["enc_z"]))
        if dmp:
            scale = r["time_scale"]
            put(
                cur,
                "/dmp",
                t,
                {
                    "cycle": cycle,
                    "s": r["s"],
                    "progress": r["progress"],
                    "time_scale": scale,
                    "tau": r["tau"],
                    "tau_eff": r["tau"] / scale if scale > 0 else None,
                    "position": _xyz(r, "dmp"),
                    "velocity": _xyz(r, "dmp_v"),
                    "goal": _xyz(r, "g"),
                    "goal_target": _xyz(r, "goal"),
                },
            )
            put(cur, "/phase_stopping", t, {"cycle": cycle, "error": r["e"], "factor": r["phase_factor"]})
            put(cur, "/dmp/pose", t, _pose_in_frame(t + cur.offset_ns, r["dmp_x"], r["dmp_y"], r["dmp_z"]))
        put(
            cur,
            "/limiter",
            t,
            {
                "cycle": cycle,
                "limited": bool(flags & rec.FLAG_LIMITED),
                "landing": bool(flags & rec.FLAG_LANDING),
                "at_rest": bool(flags & rec.FLAG_AT_REST),
                "blind_stop": bool(flags & rec.FLAG_BLIND_STOP),
                "velocity": _xyz(r, "v"),
            },
        )

    @staticmethod
    def _reply_doc(r: dict[str, Any], used: bool) -> dict[str, Any]:
        return {
            "cycle": r["cycle"],
            "arrival": r["arrival_ns"] / 1e9,
            "age": r["age"] if used else None,
            "used": used,
            "command_monitor": _pose(r, "pose"),
            "filtered": _pose(r, "filt"),
            "encoders": _pose(r, "enc"),
            "joints": [_finite(r[f"j{i}"]) for i in range(1, 7)],
            "tcount": r["tcount"],
            "ccount": r["ccount"],
            "io_word": r["io_word"],
            "alarm": r["alarm"],
        }

    def _event(self, cycle: int, payload: bytes, t_ns: int | None = None) -> None:
        """A generator event said in the work of cycle ``cycle + 1``: at ``t_ns``, that cycle's wake-up (None:
        the last cycle written)."""
        cur = self.current
        try:
            doc = json.loads(payload)
            cut = False
        except ValueError:
            doc = {"level": "warning", "source": "record", "message": payload.decode(errors="replace")}
            cut = True
        if not isinstance(doc, dict):
            return
        if cur is None or (doc.get("run_id") not in (None, cur.run_id)):
            self._recent.append((cycle, payload))
            return
        doc["cycle"] = cycle + 1  # said during the work of the cycle whose record carries cycle + 1
        doc["cut"] = cut
        doc["process"] = "generator"
        if doc.get("message_op") == "finished" and doc.get("run_id") == cur.run_id:
            cur.ended_at = cur.last_t_ns
            outcome = "fault" if doc.get("fault") else "stopped" if doc.get("stopped") else "finished"
            cur.meta["outcome_seen"] = outcome
            cur.meta["final_error"] = doc.get("final_error")
            if doc.get("fault"):
                cur.meta["fault"] = doc["fault"]
        self._put(cur, "/events", cur.last_t_ns if t_ns is None else max(t_ns, cur.last_t_ns), doc)

    def _close(self, outcome: str, extra: dict[str, Any]) -> None:
        cur, self.current = self.current, None
        if cur is None:
            return
        meta = cur.meta
        meta.pop("outcome_seen", None)
        meta.update(extra)
        meta["outcome"] = outcome
        meta["duration"] = round((cur.last_t_ns - cur.first_t_ns) / 1e9, 4)
        meta["counts"] = dict(cur.counts)
        meta["lost_records"] = self.lost
        try:
            cur.writer.add_metadata("run", {k: json.dumps(v) for k, v in meta.items()})
            cur.writer.finish()
        except (OSError, McapError) as e:
            log.error("run record %s: cannot finish the file: %s", cur.path, e)
        finally:
            with contextlib.suppress(OSError):
                cur.fp.close()
        with contextlib.suppress(OSError):
            self._sidecar(cur)
        log.info("run record: %s %s, %.1f s", cur.run_id, outcome, meta["duration"])
        with contextlib.suppress(OSError):
            prune(self.root, self.keep)
        if self.on_closed is not None:
            self.on_closed({**meta, "path": str(cur.path)})

    def _abandon(self) -> None:
        cur, self.current = self.current, None
        if cur is not None:
            with contextlib.suppress(OSError):
                cur.fp.close()

    def _sidecar(self, cur: _Open) -> None:
        meta = {k: v for k, v in cur.meta.items() if k != "outcome_seen"}
        atomic_write(sidecar_of(cur.path), json.dumps(meta, indent=1, allow_nan=False) + "\n")

    @property
    def writing(self) -> str | None:
        """The run id being recorded now, if any."""
        cur = self.current
        return cur.run_id if cur is not None else None

    def close(self, why: str = "dmpd stopped") -> None:
        """Write what is left and end the open run (as interrupted if it had not ended)."""
        self.detach(why)

    def refused(self, refusal: Refusal) -> Path | None:
        """Write the short record of a refused play (see the module docstring): the daemon's events that name
        its run (noted before this call: the refusal's among them). Its path, or None when that run has a file
        already (it began after all: a generator that died while the play waited for its confirmation)."""
        with self._lock:
            run_id = refusal.run_id
            if run_id in self._filed:
                return None
            self._plans.pop(run_id, None)
            with self._said_lock:
                said = list(self._said)
            events = [e for e, _ in self._held.pop(run_id, [])]
            events += [e for e in (*self._due, *said) if e.run_id == run_id]
            now = time.time()
            path, fp, writer, channels = self._new_file(run_id, now)
            offset = time.time_ns() - time.monotonic_ns()  # the daemon's clock onto Unix time
            plan = refusal.plan
            meta: dict[str, Any] = {
                "run_id": run_id,
                "motion": refusal.motion.get("name"),
                "start": now,
                "duration": 0.0,
                "outcome": "refused",
                "file": path.name,
                "reason": refusal.reason,
                "requested": refusal.request,
                "plan": plan,
                "counts": {"/events": len(events)},
            }
            try:
                for n, e in enumerate(events, 1):
                    t = e.monotonic_ns + offset
                    doc = {**e.doc, "process": "daemon", "cycle": None}
                    writer.add_message(
                        channels["/events"], log_time=t, data=_dumps(doc), publish_time=t, sequence=n
                    )
                writer.add_attachment(
                    now_ns := time.time_ns(),
                    now_ns,
                    "motion.json",
                    "application/json",
                    _dumps(refusal.motion),
                )
                writer.add_metadata("run", {k: json.dumps(v) for k, v in meta.items()})
                writer.add_metadata("request", {k: json.dumps(v) for k, v in refusal.request.items()})
                if plan is not None:
                    writer.add_metadata("plan", {k: json.dumps(v) for k, v in plan.items()})
                writer.finish()
            finally:
                fp.close()
            atomic_write(sidecar_of(path), json.dumps(meta, indent=1, allow_nan=False) + "\n")
            log.info("run record: %s refused: %s", run_id, path)
            with contextlib.suppress(OSError):
                prune(self.root, self.keep, self.writing)
        return path


# -- the records on disk -----------------------------------------------------------------------------------
def sidecar_of(path: Path) -> Path:
    return path.with_name(path.name + ".json")


def _sidecars(root: Path) -> list[tuple[Path, dict[str, Any]]]:
    out = []
    if not root.is_dir():
        return out
    for p in root.glob("*.mcap.json"):
        try:
            meta = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(meta, dict) and isinstance(meta.get("run_id"), str):
            out.append((p, meta))
    out.sort(key=lambda pm: (pm[1].get("start") or 0.0, pm[0].name))
    return out


def list_runs(root: Path) -> list[dict[str, Any]]:
    """Every run kept, oldest first: its sidecar (run_id, motion, start, duration, outcome, file, ...)."""
    runs = []
    for p, meta in _sidecars(root):
        mcap = p.with_name(p.name[: -len(".json")])
        meta = {**meta, "path": str(mcap), "bytes": mcap.stat().st_size if mcap.is_file() else None}
        runs.append(meta)
    return runs


class RunNotFound(LookupError):
    pass


def find_run(root: Path, run_id: str) -> dict[str, Any]:
    """The run ``run_id`` (or the only one whose id starts with it); RunNotFound naming the reason."""
    runs = list_runs(root)
    exact = [r for r in runs if r["run_id"] == run_id]
    if exact:
        return exact[-1]
    prefix = [r for r in runs if r["run_id"].startswith(run_id)] if run_id else []
    if len(prefix) == 1:
        return prefix[0]
    if prefix:
        raise RunNotFound(f"run {run_id!r} is ambiguous: {', '.join(r['run_id'] for r in prefix)}")
    raise RunNotFound(f"no run {run_id!r} is kept (`dmpctl runs` lists them)")


def remove_run(root: Path, run_id: str, writing: str | None = None) -> dict[str, Any]:
    """Delete run ``run_id``'s file and sidecar; refused while it is being written (``writing``)."""
    run = find_run(root, run_id)
    if run["run_id"] == writing:
        raise RunNotFound(f"run {run['run_id']} is being recorded; remove it once it has ended")
    mcap = Path(run["path"])
    mcap.unlink(missing_ok=True)
    sidecar_of(mcap).unlink(missing_ok=True)
    return run


def parse_run_key(keys: Any, key: str) -> tuple[str, bool]:
    """``<prefix>/runs/<id>`` or ``<prefix>/runs/<id>/file``: (the run id, whether the file is asked for);
    RequestError naming the key otherwise."""
    from dmpd.errors import RequestError

    head = f"{keys.runs}/"
    rest = key[len(head) :] if key.startswith(head) else ""
    parts = rest.split("/")
    if len(parts) == 2 and parts[1] == "file":
        parts, want = parts[:1], True
    else:
        want = False
    if len(parts) != 1 or not RUN_ID.fullmatch(parts[0]):
        raise RequestError(
            f"{key}: not a run record's key (<prefix>/runs/<run id>[/file]; `dmpctl runs` lists them)"
        )
    return parts[0], want


def summary(run: dict[str, Any]) -> dict[str, Any]:
    """What ``runs/<id>`` answers: the sidecar, and from the file its readability and message counts."""
    out = dict(run)
    path = Path(run["path"])
    if path.is_file():
        r = read_run(path)
        out["complete"] = r.complete
        if r.error:
            out["read_error"] = r.error
        out["messages"] = {t: len(m) for t, m in r.messages.items() if m}
    else:
        out["complete"] = False
        out["read_error"] = "the file is missing"
    return out


MAX_FILE = 256 * 2**20
"""A run record larger than this is not sent over the bus (copy it from the state directory)."""


def file_bytes(run: dict[str, Any]) -> bytes:
    path = Path(run["path"])
    size = path.stat().st_size
    if size > MAX_FILE:
        raise RunNotFound(f"{path.name} is {size / 2**20:.0f} MiB, more than the bus carries here; copy it")
    return path.read_bytes()


def prune(root: Path, keep: int, writing: str | None = None) -> list[str]:
    """Keep the newest ``keep`` runs; delete the older ones. Returns the run ids deleted."""
    kept = _sidecars(root)
    old = kept[: max(0, len(kept) - keep)]
    gone = []
    for p, meta in old:
        if meta.get("run_id") == writing or meta.get("outcome") == "recording":
            continue
        p.with_name(p.name[: -len(".json")]).unlink(missing_ok=True)
        p.unlink(missing_ok=True)
        gone.append(meta["run_id"])
    if gone:
        log.info("removed %d old run record(s) from %s (runs.keep: %d)", len(gone), root, keep)
    return gone


def recover(root: Path) -> list[str]:
    """At the daemon's start: a run whose sidecar still says ``recording`` was being written when dmpd
    stopped (a kill, a power cut); it is marked ``interrupted`` (its file is readable up to its last chunk:
    :func:`read_run`). Returns their run ids."""
    marked = []
    for p, meta in _sidecars(root):
        if meta.get("outcome") == "recording":
            meta["outcome"] = "interrupted"
            meta["why"] = "dmpd stopped while it was being recorded; the file ends at its last chunk"
            with contextlib.suppress(OSError):
                atomic_write(p, json.dumps(meta, indent=1) + "\n")
                marked.append(meta["run_id"])
    return marked


@dataclass
class Run:
    """A run record read back: ``messages[topic]`` (decoded JSON, in log-time order), ``log_time[topic]``
    (ns), the metadata, the attachments by name, and ``complete``: the file has its summary (False: it ends
    where its writer stopped, ``error`` says how)."""

    messages: dict[str, list[dict[str, Any]]]
    log_time: dict[str, list[int]]
    metadata: dict[str, Any]
    attachments: dict[str, bytes]
    complete: bool
    error: str | None = None
    records: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Every metadata record by its name (``run``, and a refused play's ``request`` and ``plan``)."""


def read_run(source: str | Path | IO[bytes]) -> Run:
    """Read a run record (a path or a binary stream) with the mcap reader, also one whose writer was killed
    (every whole record before the cut)."""
    fp: IO[bytes] = open(source, "rb") if isinstance(source, str | Path) else source  # noqa: SIM115
    messages: dict[str, list[dict[str, Any]]] = {t: [] for t in TOPICS}
    times: dict[str, list[int]] = {t: [] for t in TOPICS}
    metadata: dict[str, Any] = {}
    attachments: dict[str, bytes] = {}
    records: dict[str, dict[str, Any]] = {}
    complete, error = False, None
    from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata

    channels: dict[int, str] = {}
    try:
        for record in StreamReader(fp, record_size_limit=64 * 2**20).records:
            if isinstance(record, Channel):
                channels[record.id] = record.topic
            elif isinstance(record, Message):
                topic = channels.get(record.channel_id)
                if topic is not None:
                    messages.setdefault(topic, []).append(json.loads(record.data))
                    times.setdefault(topic, []).append(record.log_time)
            elif isinstance(record, Metadata):
                records[record.name] = {k: json.loads(v) for k, v in record.metadata.items()}
                if record.name == "run":
                    metadata = records["run"]
            elif isinstance(record, Attachment):
                attachments[record.name] = bytes(record.data)
            elif isinstance(record, DataEnd | Footer):
                complete = True
    except (McapError, EOFError, ValueError, OSError) as e:  # a file cut where its writer stopped
        complete, error = False, f"{type(e).__name__}: {e}"
    finally:
        if isinstance(source, str | Path):
            fp.close()
    return Run(messages, times, metadata, attachments, complete, error, records)


# -- teach records -----------------------------------------------------------------------------------------
TEACH_TOPICS: dict[str, tuple[str, dict[str, Any]]] = {
    "/teach/left": ("dmpd.TrackedPoint", _object(demo=_INT, frame=_INT, u=_NUM, v=_NUM, quality=_NUM)),
    "/teach/right": ("dmpd.TrackedPoint", _object(demo=_INT, frame=_INT, u=_NUM, v=_NUM, quality=_NUM)),
    "/teach/points": ("dmpd.StereoPoint", _object(demo=_INT, frame=_INT, t=_NUM, position=XYZ, ray_gap=_NUM)),
    "/teach/demonstration": (
        "dmpd.CleanedSample",
        _object(demo=_INT, t=_NUM, position=XYZ, velocity=XYZ, acceleration=XYZ),
    ),
    "/teach/reproduction": ("dmpd.ReproducedSample", _object(t=_NUM, position=XYZ)),
}
"""The channels of a teach record (a ``teach-<motion>-<time>.mcap`` beside the run records)."""


@dataclass
class TrackedDemonstration:
    """One demonstration as the teach tracked it: the kept points' times and 3-D positions, and the
    per-frame 2-D centres of both images (``dmpd.vision.TrackInfo``)."""

    t: Any
    x: Any
    info: Any
    source: str = ""


def write_teach_record(
    root: Path,
    name: str,
    tracked: list[TrackedDemonstration],
    cleaned: list[Any],
    motion: Any,
    reproduction: tuple[Any, Any],
    keep: int,
) -> Path:
    """A teach's record: the tracked 2-D points of both images per frame, the 3-D points, the cleaned
    demonstrations and the fit's reproduction, the motion attached, its fit as metadata; listed with the
    runs (outcome ``taught``). Times: a frame's from the kept points' (interpolated over the frame number for
    a frame whose pair was not kept), from the record's start."""
    import numpy as np

    root.mkdir(parents=True, exist_ok=True)
    now = time.time()
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now))
    safe = re.sub(r"[^A-Za-z0-9_.\-]", "_", name)[:100] or "motion"
    run_id = f"teach-{safe}-{stamp}"
    path = root / f"{stamp}-{run_id}.mcap"
    base = time.time_ns()
    with open(path, "wb") as fp:
        writer = Writer(fp, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library="dmpd")
        ch = {}
        for topic, (schema_name, schema) in TEACH_TOPICS.items():
            sid = writer.register_schema(name=schema_name, encoding="jsonschema", data=_dumps(schema))
            ch[topic] = writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        counts: dict[str, int] = {}

        def put(topic: str, t: float, doc: dict[str, Any]) -> None:
            stamp_ns = base + int(max(0.0, t) * 1e9)
            writer.add_message(ch[topic], log_time=stamp_ns, data=_dumps(doc), publish_time=stamp_ns)
            counts[topic] = counts.get(topic, 0) + 1

        def xyz(v: Any) -> dict[str, float | None]:
            return {a: _finite(float(v[i])) for i, a in enumerate("xyz")}

        for k, d in enumerate(tracked):
            info = d.info
            t = np.asarray(d.t, dtype=float)
            t0 = float(t[0]) if len(t) else 0.0
            frames = np.arange(info.frames)
            times = np.interp(frames, info.kept, t - t0) if len(info.kept) else frames * 0.0
            for side, centres, quality in (
                ("/teach/left", info.centres_left, info.quality_left),
                ("/teach/right", info.centres_right, info.quality_right),
            ):
                for f in frames:
                    u, v = centres[f]
                    doc = {
                        "demo": k,
                        "frame": int(f),
                        "u": _finite(float(u)),
                        "v": _finite(float(v)),
                        "quality": _finite(float(quality[f])),
                    }
                    put(side, float(times[f]), doc)
            for i, f in enumerate(info.kept):
                doc = {
                    "demo": k,
                    "frame": int(f),
                    "t": float(t[i]),
                    "position": xyz(d.x[i]),
                    "ray_gap": _finite(float(info.ray_gap[f])),
                }
                put("/teach/points", float(t[i] - t0), doc)
        for k, c in enumerate(cleaned):
            for i in range(len(c.t)):
                doc = {
                    "demo": k,
                    "t": float(c.t[i]),
                    "position": xyz(c.x[i]),
                    "velocity": xyz(c.xd[i]),
                    "acceleration": xyz(c.xdd[i]),
                }
                put("/teach/demonstration", float(c.t_start + c.t[i]), doc)
        rt, rx = reproduction
        for i in range(len(rt)):
            put("/teach/reproduction", float(rt[i]), {"t": float(rt[i]), "position": xyz(rx[i])})
        writer.add_attachment(base, base, "motion.json", "application/json", _dumps(motion.to_dict()))
        duration = max((float(np.ptp(np.asarray(d.t))) for d in tracked if len(d.t)), default=0.0)
        meta = {
            "run_id": run_id,
            "motion": name,
            "start": now,
            "duration": round(duration, 4),
            "outcome": "taught",
            "file": path.name,
            "kind": "teach",
            "sources": [d.source for d in tracked],
            "fit": {
                k: v
                for k, v in motion.fit.items()
                if isinstance(v, int | bool | str) or (isinstance(v, float) and math.isfinite(v))
            },
            "counts": counts,
        }
        writer.add_metadata("run", {k: json.dumps(v) for k, v in meta.items()})
        writer.finish()
    atomic_write(sidecar_of(path), json.dumps(meta, indent=1, allow_nan=False) + "\n")
    prune(root, keep)
    return path
