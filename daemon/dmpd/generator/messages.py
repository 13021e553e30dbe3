"""The pipe protocol between the daemon and its generator process, as small typed messages.

Daemon -> generator: :class:`Play`, :class:`Stop`, :class:`Ack`, :class:`Shutdown`, :class:`UseArmModel`.
Generator -> daemon: :class:`Ready`, :class:`Status`, :class:`Finished`, :class:`Fault`, :class:`Rejected`,
:class:`Accepted`, :class:`Acked`, :class:`ArmIdentified`.

On the wire (a ``multiprocessing`` Pipe, pickled) every message is a plain dict with an ``op`` naming its
kind: plain data only, so the two ends need not share class definitions beyond this module, and a message
from a newer or older end is refused by :func:`from_wire` with the reason, never half-understood: an
unknown ``op``, a field it does not know or one it needs missing (every field without a default here).
A play carries ``deadline_ns``: the CLOCK_MONOTONIC time (ns; one clock for every process of the machine)
after which it must not start, because the client that asked has stopped waiting for the answer; ``None``:
no deadline. A play's plan and the status stay dicts inside their messages: the plan is validated again by the
generator (``dmpd.generator.plan.parse_plan``), and the status fields are what the generator reports (see
``GeneratorLoop.status``), passed through to ``dmpd/status``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar


class UnknownMessage(ValueError):
    """A pipe message that is not one of this protocol's (unknown ``op``, missing or extra fields)."""


@dataclass(frozen=True)
class Message:
    op: ClassVar[str] = ""

    def to_wire(self) -> dict[str, Any]:
        return {"op": self.op, **{f.name: getattr(self, f.name) for f in dataclasses.fields(self)}}

    @classmethod
    def _from_fields(cls, data: dict[str, Any]) -> Message:
        return cls(**data)


# -- daemon -> generator -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Play(Message):
    """Play (or queue) ``plan``: run_id, motion (a motion document), goal, tau, start, queue; not after
    ``deadline_ns`` (CLOCK_MONOTONIC ns, see the module docstring)."""

    op: ClassVar[str] = "play"
    plan: dict[str, Any] = field(default_factory=dict)
    deadline_ns: int | None = None

    def __post_init__(self) -> None:
        d = self.deadline_ns
        if d is not None and (isinstance(d, bool) or not isinstance(d, int)):
            raise TypeError(f"deadline_ns: expected CLOCK_MONOTONIC ns (an integer) or None, got {d!r}")

    def overdue(self, now_ns: int | None = None) -> float | None:
        """Seconds since the deadline passed (``now_ns``: CLOCK_MONOTONIC, default now), else None."""
        if self.deadline_ns is None:
            return None
        late = (time.monotonic_ns() if now_ns is None else now_ns) - self.deadline_ns
        return late / 1e9 if late > 0 else None

    def to_wire(self) -> dict[str, Any]:
        return {**self.plan, "op": self.op, "deadline_ns": self.deadline_ns}

    @classmethod
    def _from_fields(cls, data: dict[str, Any]) -> Message:
        plan = dict(data)
        return cls(plan=plan, deadline_ns=plan.pop("deadline_ns", None))


@dataclass(frozen=True)
class Stop(Message):
    """Bring the arm to rest smoothly (the run ends as stopped)."""

    op: ClassVar[str] = "stop"


@dataclass(frozen=True)
class Ack(Message):
    """Acknowledge a fault; answered by :class:`Acked` with the same ``id``."""

    op: ClassVar[str] = "ack"
    id: str | None


@dataclass(frozen=True)
class Shutdown(Message):
    """Stop smoothly, END to the robot, exit."""

    op: ClassVar[str] = "shutdown"


@dataclass(frozen=True)
class UseArmModel(Message):
    """The identified arm model the daemon kept (``model``: :meth:`dmpd.robot.identify.ArmModel.to_dict`):
    the feedback check and phase stopping use it from the next cycle at rest."""

    op: ClassVar[str] = "use_arm_model"
    model: dict[str, Any]


# -- generator -> daemon -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Ready(Message):
    """The robot session is open; ``pose``: where the arm is."""

    op: ClassVar[str] = "ready"
    pose: list[float]


@dataclass(frozen=True)
class Status(Message):
    """What the generator reports a few times a second and on every mode change (``fields``: mode, run_id,
    motion, progress, goal, link, fault, arm, stats, ...; see ``GeneratorLoop.status``)."""

    op: ClassVar[str] = "status"
    fields: dict[str, Any] = field(default_factory=dict)

    @property
    def run_id(self) -> str | None:
        return self.fields.get("run_id")

    def to_wire(self) -> dict[str, Any]:
        return {"op": self.op, **self.fields}

    @classmethod
    def _from_fields(cls, data: dict[str, Any]) -> Message:
        return cls(fields=dict(data))


@dataclass(frozen=True)
class Finished(Message):
    """A run ended: finished, ``stopped`` early, or by ``fault``; ``final_error``: the arm to the goal.
    ``replaced_by``: the run whose ``replace`` stopped it, asked ``by`` (the requester as it named
    itself)."""

    op: ClassVar[str] = "finished"
    run_id: str
    final_error: float | None = None
    stopped: bool = False
    fault: str | None = None
    replaced_by: str | None = None
    by: str | None = None

    def to_wire(self) -> dict[str, Any]:
        out = super().to_wire()
        for name in ("fault", "replaced_by", "by"):  # absent unless they say something
            if out[name] is None:
                del out[name]
        return out


@dataclass(frozen=True)
class Fault(Message):
    """The generator entered FAULT (or could not open the robot) for ``reason``."""

    op: ClassVar[str] = "fault"
    reason: str


@dataclass(frozen=True)
class Rejected(Message):
    """The play ``run_id`` was refused for ``reason``."""

    op: ClassVar[str] = "rejected"
    run_id: str
    reason: str


@dataclass(frozen=True)
class Accepted(Message):
    """The play ``run_id`` was taken but starts later: ``starts`` "queued" (after run ``after`` hands over)
    or "after_stop" (run ``replaced`` is being stopped smoothly first; ``replaced`` also names a deferred
    play it replaced). ``goal``: where it will go, as known now. (A play that starts at once is confirmed by
    the status showing it.)"""

    op: ClassVar[str] = "accepted"
    run_id: str
    starts: str
    replaced: str | None = None
    after: str | None = None
    goal: list[float] | None = None


@dataclass(frozen=True)
class Acked(Message):
    """The outcome of :class:`Ack` ``id``: ``ok`` with the fault ``cleared`` (None: there was none), or not
    ok with the ``reason`` the fault remains; ``mode`` after it."""

    op: ClassVar[str] = "acked"
    id: str | None
    ok: bool
    mode: str
    cleared: str | None = None
    reason: str | None = None

    def to_wire(self) -> dict[str, Any]:
        out = super().to_wire()
        del out["reason" if self.ok else "cleared"]
        return out


@dataclass(frozen=True)
class ArmIdentified(Message):
    """The arm model fitted to the replies of the motion that just ended (``model``: the document of
    :meth:`dmpd.robot.identify.ArmModel.to_dict`, identified or not); ``in_use``: the generator took it
    (identified, from a motion that did not end in FAULT), so it is the one to keep."""

    op: ClassVar[str] = "arm_identified"
    model: dict[str, Any]
    in_use: bool = False


ToGenerator = Play | Stop | Ack | Shutdown | UseArmModel
FromGenerator = Ready | Status | Finished | Fault | Rejected | Accepted | Acked | ArmIdentified

KINDS: dict[str, type[Message]] = {
    k.op: k
    for k in (
        Play,
        Stop,
        Ack,
        Shutdown,
        UseArmModel,
        Ready,
        Status,
        Finished,
        Fault,
        Rejected,
        Accepted,
        Acked,
        ArmIdentified,
    )
}


def from_wire(data: Any) -> Message:
    """The typed message for a dict received on the pipe; :class:`UnknownMessage` naming what is wrong."""
    if not isinstance(data, dict):
        raise UnknownMessage(f"expected a dict with an op, got {type(data).__name__}")
    fields = dict(data)
    op = fields.pop("op", None)
    kind = KINDS.get(op) if isinstance(op, str) else None
    if kind is None:
        raise UnknownMessage(f"unknown op {op!r}")
    try:
        return kind._from_fields(fields)
    except TypeError as e:
        raise UnknownMessage(f"{op}: {e}") from None
