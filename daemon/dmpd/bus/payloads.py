"""Parsing and validation of every payload on the bus.

Payloads are JSON whatever the Zenoh encoding says (zenoh-cli sends ``zenoh/bytes``). Each parser either
returns a clean value or raises :class:`PayloadError` naming the key, the field and the reason; it never
changes anything itself, so a rejected input leaves the daemon as it was. The checks are cheap enough for the
generator's cycle (a goal is three floats and six comparisons).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dmpd.config import WorkspaceConfig
from dmpd.motion import TAU_MAX, TAU_MIN, motion_name_problem, show

MAX_PAYLOAD_BYTES = 1 << 20
"""Largest payload accepted (an imported motion with its demonstration fits comfortably)."""
MAX_OBSTACLES = 64
MAX_REASON = 300
"""Characters of an error message's reason: whatever a client sends, the answer stays a line or two."""
MAX_COORDINATE = 100.0
"""Obstacles may lie outside the workspace, but not absurdly far (|x| <= 100 m)."""


class PayloadError(ValueError):
    """A payload was rejected. ``key`` is the bus key, ``field`` the offending part, ``reason`` why."""

    def __init__(self, key: str, field: str, reason: str) -> None:
        self.key = _clip(key, 120)
        self.field = _clip(field, 80)
        self.reason = _clip(reason, MAX_REASON)
        text = f"{self.key}: {self.field}: {self.reason}" if field else f"{self.key}: {self.reason}"
        super().__init__(text)


def _clip(text: str, limit: int) -> str:
    text = str(text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def show_number(v: float) -> str:
    """A coordinate for a message: 0.1 um below 10 km, else 6 significant digits (1e308 reads "1e+308",
    not 309 digits)."""
    return f"{v:.4f}" if abs(v) < 1e4 else f"{v:.6g}"


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def decode_json(
    key: str,
    payload: bytes | bytearray | memoryview | str,
    limit: int = MAX_PAYLOAD_BYTES,
    what: str = "",
) -> Any:
    """Decode a JSON payload of at most ``limit`` bytes (``what`` says whose limit it is, in the refusal);
    NaN and Infinity literals are refused."""
    if isinstance(payload, str):
        text = payload
    else:
        raw = bytes(payload)
        if len(raw) > limit:
            raise PayloadError(key, "payload", f"{len(raw)} bytes, more than {limit}{what}")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise PayloadError(key, "payload", "not UTF-8 text") from None
    if not text.strip():
        raise PayloadError(key, "payload", "empty; expected JSON")
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except (ValueError, RecursionError) as e:
        raise PayloadError(key, "payload", f"not valid JSON ({_clip(str(e), 120)})") from None


def _number(key: str, field: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise PayloadError(key, field, f"expected a number, got {_show(v)}")
    try:
        f = float(v)
    except OverflowError:  # an integer literal beyond the float range (JSON allows any length)
        raise PayloadError(key, field, "must be finite (the number is beyond the float range)") from None
    if not math.isfinite(f):
        raise PayloadError(key, field, "must be finite")
    return f


_show = show


def parse_point(key: str, field: str, v: Any) -> np.ndarray:
    """``[x, y, z]`` of finite numbers, as a float array of shape (3,)."""
    if not isinstance(v, list | tuple) or len(v) != 3:
        raise PayloadError(key, field, f"expected [x, y, z] in metres, got {_show(v)}")
    return np.array([_number(key, f"{field}[{i}]", c) for i, c in enumerate(v)], dtype=float)


def check_in_workspace(key: str, field: str, p: np.ndarray, ws: WorkspaceConfig) -> np.ndarray:
    """Reject a point outside the workspace box, naming the first axis that is out."""
    for i, axis in enumerate("xyz"):
        if not ws.min[i] <= p[i] <= ws.max[i]:
            raise PayloadError(
                key,
                field,
                f"{axis} = {show_number(p[i])} m is outside the workspace [{ws.min[i]}, {ws.max[i]}]",
            )
    return p


def parse_start_words(words: Sequence[str]) -> str | list[float]:
    """A ``--start`` on a command line (dmpctl play, the generator's own CLI): ``current`` or ``X Y Z``
    metres; ValueError naming what is expected."""
    if list(words) == ["current"]:
        return "current"
    try:
        if len(words) == 3:
            return [float(v) for v in words]
    except ValueError:
        pass
    raise ValueError("expected current or X Y Z")


def parse_goal(key: str, v: Any, ws: WorkspaceConfig) -> np.ndarray:
    """A goal: ``[x, y, z]`` metres inside the workspace box."""
    return check_in_workspace(key, "goal", parse_point(key, "goal", v), ws)


def parse_tau(key: str, v: Any, field: str = "tau") -> float:
    """A duration in seconds, TAU_MIN..TAU_MAX."""
    tau = _number(key, field, v)
    if not TAU_MIN <= tau <= TAU_MAX:
        raise PayloadError(key, field, f"{tau:g} s is outside {TAU_MIN}..{TAU_MAX} s")
    return tau


def parse_obstacles(key: str, v: Any) -> np.ndarray:
    """Point obstacles ``[[x, y, z], ...]`` as an (m, 3) array; ``[]`` clears."""
    if not isinstance(v, list):
        raise PayloadError(key, "obstacles", f"expected a list of [x, y, z], got {_show(v)}")
    if len(v) > MAX_OBSTACLES:
        raise PayloadError(key, "obstacles", f"{len(v)} points, at most {MAX_OBSTACLES}")
    pts = np.zeros((len(v), 3))
    for i, p in enumerate(v):
        pts[i] = parse_point(key, f"obstacles[{i}]", p)
        if np.any(np.abs(pts[i]) > MAX_COORDINATE):
            raise PayloadError(key, f"obstacles[{i}]", f"farther than {MAX_COORDINATE} m from the base")
    return pts


def check_motion_name(key: str, name: Any, field: str = "motion") -> str:
    """A motion name safe as a file name: see :data:`dmpd.motion.MOTION_NAME`."""
    problem = motion_name_problem(name)
    if problem is not None:
        raise PayloadError(key, field, problem)
    return name


def _object(key: str, v: Any, allowed: Sequence[str], required: Sequence[str]) -> Mapping[str, Any]:
    if not isinstance(v, dict):
        raise PayloadError(key, "payload", f"expected a JSON object, got {_show(v)}")
    for k in v:
        if k not in allowed:
            raise PayloadError(key, str(k), f"unknown field (allowed: {', '.join(allowed)})")
    for k in required:
        if k not in v:
            raise PayloadError(key, k, "missing")
    return v


@dataclass(frozen=True)
class PlayRequest:
    """A validated ``play`` request.

    ``tau`` (or its synonym ``duration``) is the motion's duration in seconds; ``None`` keeps the learned one.
    ``start`` is ``None`` (start where the robot is; the motion's shape is played from there),
    ``"current"`` (the same, stated) or a point to approach first. ``queue``: start this motion before the
    running one ends, taking over its position and velocity (sequencing, thesis 2.7); otherwise a play
    is refused while another one runs, unless ``replace`` (a smooth stop of the running one, then this
    one). ``by``: who asks, as the requester names itself (``user@host``; named in refusals, replies and the
    replaced run's end; not authenticated). ``deadline``: when the client stops waiting for the answer
    (CLOCK_REALTIME, Unix seconds), after which the play must not start (``dmpd.queries.play``); ``None``:
    no deadline.
    """

    motion: str
    goal: np.ndarray | None = None
    tau: float | None = None
    start: np.ndarray | str | None = None
    queue: bool = False
    deadline: float | None = None
    replace: bool = False
    by: str = ""
    dry_run: bool = False
    """Answer with the plan (``dmpd.generator.dryrun``) instead of playing: nothing moves."""
    trajectory: bool = False
    """With ``dry_run``: the plan's samples too (t, x, time scale, joints), for a plot."""
    plan_id: str | None = None
    """A dry run's ``plan_id``: its plan is reused when nothing it depends on changed (else planned anew)."""


PLAY_FIELDS = (
    "motion",
    "goal",
    "tau",
    "duration",
    "start",
    "queue",
    "replace",
    "by",
    "deadline",
    "dry_run",
    "trajectory",
    "plan_id",
)
"""The fields a ``play`` request may have."""
MAX_BY = 120
"""Characters of a play's ``by`` (who asked)."""


def parse_play(key: str, v: Any, ws: WorkspaceConfig) -> PlayRequest:
    """A ``play`` request: a motion name alone, or an object with motion, goal, tau or duration, start,
    queue, deadline."""
    if isinstance(v, str):  # `dmp/play` with a bare name is what people type first
        v = {"motion": v}
    d = _object(
        key,
        v,
        PLAY_FIELDS,
        ("motion",),
    )
    name = check_motion_name(key, d["motion"])
    goal = parse_goal(key, d["goal"], ws) if d.get("goal") is not None else None
    if d.get("tau") is not None and d.get("duration") is not None:
        raise PayloadError(key, "duration", "give tau or duration (the same thing, seconds), not both")
    tau = None
    if d.get("tau") is not None:
        tau = parse_tau(key, d["tau"])
    elif d.get("duration") is not None:
        tau = parse_tau(key, d["duration"], "duration")
    start: np.ndarray | str | None = None
    s = d.get("start")
    if s == "current":
        start = "current"
    elif s is not None:
        if isinstance(s, str):
            raise PayloadError(key, "start", f'expected "current" or [x, y, z], got {_show(s)}')
        start = check_in_workspace(key, "start", parse_point(key, "start", s), ws)
    queue = d.get("queue", False)
    if not isinstance(queue, bool):
        raise PayloadError(key, "queue", f"expected true or false, got {_show(queue)}")
    if queue and start is not None:
        raise PayloadError(key, "start", "a queued motion starts where the running one is; give no start")
    replace = d.get("replace", False)
    if not isinstance(replace, bool):
        raise PayloadError(key, "replace", f"expected true or false, got {_show(replace)}")
    if replace and queue:
        raise PayloadError(
            key, "replace", "give replace (stop the running motion, then play) or queue, not both"
        )
    by = d.get("by") or ""
    if not isinstance(by, str) or len(by) > MAX_BY or not by.isprintable():
        raise PayloadError(
            key, "by", f"expected a printable name of at most {MAX_BY} characters, got {_show(by)}"
        )
    deadline = None
    if d.get("deadline") is not None:
        deadline = _number(key, "deadline", d["deadline"])
        if deadline <= 0:
            raise PayloadError(key, "deadline", f"expected Unix time in seconds, got {deadline:g}")
    dry_run, trajectory = d.get("dry_run", False), d.get("trajectory", False)
    for field, flag in (("dry_run", dry_run), ("trajectory", trajectory)):
        if not isinstance(flag, bool):
            raise PayloadError(key, field, f"expected true or false, got {_show(flag)}")
    if trajectory and not dry_run:
        raise PayloadError(key, "trajectory", "only with dry_run (a play answers with its run, not a plan)")
    plan_id = d.get("plan_id")
    if plan_id is not None and (not isinstance(plan_id, str) or not plan_id.isalnum() or len(plan_id) > 32):
        raise PayloadError(key, "plan_id", f"expected the plan_id of a dry run, got {_show(plan_id)}")
    return PlayRequest(
        motion=name,
        goal=goal,
        tau=tau,
        start=start,
        queue=queue,
        deadline=deadline,
        replace=replace,
        by=by,
        dry_run=dry_run,
        trajectory=trajectory,
        plan_id=plan_id,
    )


@dataclass(frozen=True)
class TeachRequest:
    """A validated ``teach`` request: ``source`` is ``"camera"`` (the configured camera), a recording
    directory or ``LEFT.mp4,RIGHT.mp4``; ``sources`` all the demonstrations of one motion (``source`` is the
    first)."""

    name: str
    source: str = "camera"
    sources: tuple[str, ...] = ()
    seconds: float | None = None
    overwrite: bool = False
    sample: tuple[int, int, int, int] | None = None
    """x, y, w, h inside the ball in the first left frame (of the first source), for this teach only."""
    colour: str | None = None
    """The ball's colour (a name of ``dmpd.vision.detect.COLOURS``): the automatic detection looks only
    for it."""
    accept: bool = False
    """Store the motion even if its fit misses the learner's tolerance."""


TEACH_COLOURS = ("red", "orange", "yellow", "green", "cyan", "blue", "purple", "magenta")
"""The colour names a teach accepts (``dmpd.vision.detect.COLOURS``; checked equal by the tests)."""

MAX_TEACH_SOURCES = 20
"""Demonstrations one teach may learn from."""


def parse_teach(key: str, v: Any) -> TeachRequest:
    """A ``teach`` request: an object with name and optional source, seconds (0.5..600), overwrite."""
    d = _object(key, v, ("name", "source", "seconds", "overwrite", "sample", "colour", "accept"), ("name",))
    name = check_motion_name(key, d["name"], "name")
    source = d.get("source", "camera")
    sources = tuple(source) if isinstance(source, list) else (source,)  # several demonstrations of one motion
    if not 1 <= len(sources) <= MAX_TEACH_SOURCES:
        raise PayloadError(key, "source", f"expected 1..{MAX_TEACH_SOURCES} sources, got {len(sources)}")
    for one in sources:
        if not isinstance(one, str) or not one or "\x00" in one:
            raise PayloadError(key, "source", f'expected "camera" or a recording directory, got {_show(one)}')
    source = sources[0]
    seconds = None
    if d.get("seconds") is not None:
        seconds = _number(key, "seconds", d["seconds"])
        if not 0.5 <= seconds <= 600:
            raise PayloadError(key, "seconds", f"{seconds:g} s is outside 0.5..600 s")
    overwrite = d.get("overwrite", False)
    if not isinstance(overwrite, bool):
        raise PayloadError(key, "overwrite", f"expected true or false, got {_show(overwrite)}")
    accept = d.get("accept", False)
    if not isinstance(accept, bool):
        raise PayloadError(key, "accept", f"expected true or false, got {_show(accept)}")
    sample = None
    if d.get("sample") is not None:
        raw = d["sample"]
        if (
            not isinstance(raw, list)
            or len(raw) != 4
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in raw)
            or raw[0] < 0
            or raw[1] < 0
            or raw[2] < 1
            or raw[3] < 1
        ):
            raise PayloadError(
                key, "sample", f"expected [x, y, w, h] pixels (x, y >= 0, w, h >= 1), got {_show(raw)}"
            )
        sample = (raw[0], raw[1], raw[2], raw[3])
    colour = d.get("colour")
    if colour is not None and colour not in TEACH_COLOURS:
        raise PayloadError(key, "colour", f"expected one of {', '.join(TEACH_COLOURS)}, got {_show(colour)}")
    if colour is not None and sample is not None:
        raise PayloadError(key, "colour", "give a sample region or a colour, not both")
    return TeachRequest(
        name=name,
        source=source,
        sources=sources,
        seconds=seconds,
        overwrite=overwrite,
        sample=sample,
        colour=colour,
        accept=accept,
    )


def event(level: str, source: str, message: str, **extra: Any) -> bytes:
    """An event payload for ``<prefix>/events``: ``{"level", "source", "message", "time", ...}``; ``time``:
    when it was said (Unix seconds, the sender's clock; ``extra`` may give its own).

    A non-finite number in ``extra`` (a statistic of nothing, say) becomes ``null``: what goes on the bus is
    always valid JSON, which has no NaN."""
    body = {"level": level, "source": source, "message": message, "time": time.time(), **extra}
    return json.dumps(_finite_or_null(body), allow_nan=False).encode()


def _finite_or_null(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _finite_or_null(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite_or_null(x) for x in v]
    return v
