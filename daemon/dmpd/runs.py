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
- ``/events``: the generator's events in order (mode changes with the current goal, accepted puts, refusals,
  faults, the messages to the daemon: the end of the run with its outcome), each with its ``cycle``;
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

Retention: the newest ``runs.keep`` runs are kept; older ones are deleted when a run ends (as the live
recordings of teaches are, ``teach.keep_recordings``).
"""

from __future__ import annotations

import contextlib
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
OUTCOMES = ("recording", "finished", "stopped", "fault", "interrupted")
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
        _object(level=_STR, source=_STR, message=_STR, time=_NUM, run_id=_STR, cycle=_INT, cut=_BOOL),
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


class RunWriter:
    """Writes the runs the generator's ring carries into ``root`` (see the module docstring); ``keep``:
    runs kept. Thread-safe: ``drain`` runs in a worker thread, the rest on the daemon's loop."""

    def __init__(
        self, root: Path, keep: int, on_closed: Callable[[dict[str, Any]], None] | None = None
    ) -> None:
        self.root = root
        self.keep = keep
        self.on_closed = on_closed
        """Called (in the writer's thread) with a run's sidecar once its file is complete."""
        self.ring: CycleRing | None = None
        self.current: _Open | None = None
        self.lost = 0
        self.error: str | None = None  # the last write error (a full disk): said once, recording goes on
        self._plans: dict[str, dict[str, Any]] = {}  # run id -> what the daemon asked (motion, goal, tau)
        self._recent: deque[tuple[int, bytes]] = deque(maxlen=64)  # events not in a run yet
        self._lock = threading.Lock()

    # -- the daemon's side ----------------------------------------------------------------------------------
    def attach(self, ring: CycleRing | None) -> None:
        """Take records from ``ring`` (a new generator's) from now on."""
        with self._lock:
            self.ring = ring
            self._recent.clear()

    def expect(self, plan: dict[str, Any]) -> None:
        """The daemon hands the generator ``plan``: keep its motion and request for the run's file."""
        run_id = plan.get("run_id")
        if isinstance(run_id, str):
            with self._lock:
                self._plans[run_id] = plan
                while len(self._plans) > 16:
                    self._plans.pop(next(iter(self._plans)))

    def detach(self, why: str) -> None:
        """The generator is gone (``why``): what its ring still holds is written, the open run ends as
        interrupted."""
        self.drain()
        with self._lock:
            self.ring = None
            if self.current is not None:
                self._close("interrupted", {"why": why})

    # -- draining -------------------------------------------------------------------------------------------
    def drain(self) -> None:
        """Write what the ring holds that is new (called a few times a second, off the daemon's loop)."""
        with self._lock:
            ring = self.ring
            if ring is None:
                return
            cycles, events = ring.take()
            self.lost = ring.lost
            try:
                self._dispatch(cycles, events)
                if self.current is not None:
                    self.current.writer.flush()  # a chunk per drain: a kill loses at most one drain
            except OSError as e:
                if self.error is None:
                    log.error("run record: cannot write (%s); the run goes on unrecorded", e)
                self.error = str(e)
                self._abandon()

    def _dispatch(self, cycles: list[tuple[Any, ...]], events: list[tuple[int, bytes]]) -> None:
        pending = deque(events)
        for values in cycles:
            r = decode_cycle(values, reply=False)  # (the reply's fields: only for a record written)
            cycle = r["cycle"]
            run = r["run"]
            cur = self.current
            if run and (cur is None or cur.run_id != run):
                if cur is not None:
                    self._close(self._outcome(cur), {})
                self._open(r, pending)
                cur = self.current
            while pending and pending[0][0] < cycle:  # an event said in the cycle before this record's end
                self._event(*pending.popleft())
            if cur is None:
                continue
            if run == "" and r["last_run"] != cur.run_id:  # another run ended since: not this one's tail
                self._close(self._outcome(cur), {})
                continue
            decode_reply(values, r)
            self._cycle(cur, r)
            if cur.ended_at is not None and not run and self._at_rest(r):
                self._close(self._outcome(cur), {})
            elif cur.ended_at is not None and r["t_ns"] - cur.ended_at > TAIL * 1e9:
                self._close(self._outcome(cur), {"tail": f"not at rest {TAIL:g} s after its end"})
        while pending:
            self._event(*pending.popleft())

    @staticmethod
    def _at_rest(r: dict[str, Any]) -> bool:
        flags = r["flags"]
        if r["mode"] == "FAULT":
            return not flags & rec.FLAG_BLIND_STOP
        return r["mode"] in ("IDLE", "HOLD") and bool(flags & rec.FLAG_AT_REST)

    def _outcome(self, cur: _Open) -> str:
        return cur.meta.get("outcome_seen") or "interrupted"

    # -- one file -------------------------------------------------------------------------------------------
    def _open(self, r: dict[str, Any], pending: deque[tuple[int, bytes]]) -> None:
        run_id = r["run"]
        safe = run_id if RUN_ID.fullmatch(run_id) else re.sub(r"[^A-Za-z0-9_.\-]", "_", run_id)[:128] or "run"
        now = time.time()
        self.root.mkdir(parents=True, exist_ok=True)
        path = self.root / f"{time.strftime('%Y%m%d-%H%M%S', time.localtime(now))}-{safe}.mcap"
        plan = self._plans.pop(run_id, {})
        motion = plan.get("motion") if isinstance(plan.get("motion"), dict) else None
        meta: dict[str, Any] = {
            "run_id": run_id,
            "motion": (motion or {}).get("name"),
            "start": now,
            "duration": 0.0,
            "outcome": "recording",
            "file": path.name,
            "requested": {k: plan.get(k) for k in ("goal", "tau", "start", "queue") if k in plan},
        }
        fp = open(path, "wb")  # noqa: SIM115 (closed by _close)
        writer = Writer(fp, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library="dmpd")
        channels = {}
        for topic, (name, schema) in TOPICS.items():
            sid = writer.register_schema(name=name, encoding="jsonschema", data=_dumps(schema))
            channels[topic] = writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        offset = time.time_ns() - r["t_ns"]  # the loop's clock (monotonic) onto Unix time
        if motion is not None:
            writer.add_attachment(
                now_ns := time.time_ns(), now_ns, "motion.json", "application/json", _dumps(motion)
            )
        self.current = _Open(run_id, path, meta, fp, writer, channels, offset, r["t_ns"], r["t_ns"])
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

    def _event(self, cycle: int, payload: bytes) -> None:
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
        if doc.get("message_op") == "finished" and doc.get("run_id") == cur.run_id:
            cur.ended_at = cur.last_t_ns
            outcome = "fault" if doc.get("fault") else "stopped" if doc.get("stopped") else "finished"
            cur.meta["outcome_seen"] = outcome
            cur.meta["final_error"] = doc.get("final_error")
            if doc.get("fault"):
                cur.meta["fault"] = doc["fault"]
        t = cur.last_t_ns
        self._put(cur, "/events", t, doc)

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


def read_run(source: str | Path | IO[bytes]) -> Run:
    """Read a run record (a path or a binary stream) with the mcap reader, also one whose writer was killed
    (every whole record before the cut)."""
    fp: IO[bytes] = open(source, "rb") if isinstance(source, str | Path) else source  # noqa: SIM115
    messages: dict[str, list[dict[str, Any]]] = {t: [] for t in TOPICS}
    times: dict[str, list[int]] = {t: [] for t in TOPICS}
    metadata: dict[str, Any] = {}
    attachments: dict[str, bytes] = {}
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
            elif isinstance(record, Metadata) and record.name == "run":
                metadata = {k: json.loads(v) for k, v in record.metadata.items()}
            elif isinstance(record, Attachment):
                attachments[record.name] = bytes(record.data)
            elif isinstance(record, DataEnd | Footer):
                complete = True
    except (McapError, EOFError, ValueError, OSError) as e:  # a file cut where its writer stopped
        complete, error = False, f"{type(e).__name__}: {e}"
    finally:
        if isinstance(source, str | Path):
            fp.close()
    return Run(messages, times, metadata, attachments, complete, error)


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
