"""The answers to the daemon's gets and actions: status, cameras, play, stop, ack, and the STATUS line.

Plain functions that take what they need as arguments (the config, the store, the generator's supervisor,
an ``event`` callback) and return the reply as a dict or raise ``RequestError``/``PayloadError`` with the
message the requester sees. ``dmpd.service.Daemon`` declares the keys and routes each query here;
teach and recognize are ``dmpd.jobs``. docs/service.md describes the replies.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import os
import time
import uuid
from typing import Any

import dmpd
from dmpd.bus.payloads import PlayRequest, decode_json, parse_play
from dmpd.config import CameraConfig, Config
from dmpd.errors import RequestError
from dmpd.generator.messages import Accepted
from dmpd.runs import Refusal
from dmpd.store import MotionStore, StoreError, UnknownMotion
from dmpd.supervisor import EventFn, GeneratorSupervisor

log = logging.getLogger("dmpd")

PLAY_REPLY_MARGIN = 0.25
"""Seconds before the client's deadline by which a play must have started: the reply's way back to the
client (and a little disagreement between its clock and this machine's)."""

ARM_JOINTS_WAIT = 5.0
"""Seconds a play (or its dry run) waits for the arm's joints when none is known yet: right after dmpd or its
generator started, the controller's first reply is still on its way; later, a link that is down."""


def status(
    config: Config,
    store: MotionStore,
    gen: GeneratorSupervisor,
    uptime: float,
    teaching: dict[str, Any] | None,
    status_text: str,
) -> dict[str, Any]:
    """The reply to a get on ``status``: the generator's newest status (its pipe, never a bus sample), the
    supervision, the robot, the limits, the library and the job running."""
    st = gen.status
    return {
        "version": dmpd.__version__,
        "uptime": round(uptime, 3),
        "mode": st.get("mode", "UNAVAILABLE" if gen.process is None else "STARTING"),
        "motion": st.get("motion"),
        "run_id": st.get("run_id"),
        "progress": st.get("progress"),
        "phase": st.get("s"),
        "limited": st.get("limited"),
        "pose": st.get("pose"),
        "x": st.get("x"),
        "goal": st.get("goal"),
        "pending_goal": st.get("pending_goal"),
        "obstacles": st.get("obstacles", []),
        "tau": st.get("tau"),
        "time_scale": st.get("time_scale"),
        "tau_eff": st.get("tau_eff"),
        "link": st.get("link"),
        "fault": st.get("fault"),
        "generator": {
            "healthy": gen.healthy(),
            "pid": gen.process.pid if gen.process is not None and gen.alive() else None,
            "restarts": gen.restarts,
            "error": gen.error,
            "failed_starts": gen.failed_starts,
            "next_start_in": gen.next_start_in(),
            "stats": st.get("stats"),
            "pipe": st.get("pipe"),
        },
        "robot": {
            "backend": config.robot.backend,
            "host": config.robot.host,
            "port": config.robot.port,
            "cycle": config.robot.cycle,
            **(st.get("arm") or {}),
        },
        "limits": dataclasses.asdict(config.limits),
        "workspace": dataclasses.asdict(config.workspace),
        "store": {
            "path": str(store.path),
            "motions": len(store.names()),
            "read_only": store.read_only,
        },
        "teaching": teaching,
        "status": status_text,
    }


def idle_status(teaching: dict[str, Any] | None, st: dict[str, Any]) -> str:
    """The systemd STATUS line: the job running, else the generator's mode (``st``: its newest status)."""
    if teaching is not None:
        return f"teaching {teaching['name']}"
    mode = st.get("mode", "STARTING")
    if mode in ("PLAYING", "APPROACH", "SETTLING") and st.get("motion"):
        p = st.get("progress")
        pct = f" {100 * p + 0.0:.0f}%" if isinstance(p, int | float) else ""  # + 0.0: never "-0%"
        return f"{mode.lower()} {st['motion']}{pct}"
    if mode == "FAULT":
        return f"FAULT: {st.get('fault')}"
    return f"{mode.lower()}; link {'up' if st.get('link', True) else 'lost'}"


async def cameras(cam: CameraConfig) -> dict[str, Any]:
    """The V4L2 devices on this machine (path, name, accessible) and the configured cameras, each with
    what would stop it from opening."""
    from dmpd.vision.sources import camera_device_path, camera_hint, list_cameras

    configured = []
    for role, dev in (("left", cam.left), ("right", cam.right)):
        if not dev or (role == "right" and cam.side_by_side):
            continue
        path = camera_device_path(dev)
        ok = path.exists() and os.access(path, os.R_OK | os.W_OK)
        configured.append(
            {"role": role, "device": dev, "path": str(path), "ok": ok, "hint": camera_hint(dev)}
        )
    return {
        "cameras": await asyncio.to_thread(list_cameras),
        "configured": configured,
        "source": cam.source,
        "side_by_side": cam.side_by_side,
    }


class Plans:
    """The newest dry runs, so that a play of one is not planned twice (``Client.play`` asks for the plan,
    then plays it by its ``plan_id``): a plan is reused only for the same motion document, goal, tau and
    start, from the arm at rest where it was planned (the generator's hold and joints unchanged)."""

    KEEP = 16

    def __init__(self) -> None:
        self._plans: dict[str, tuple[tuple[Any, ...], dict[str, Any]]] = {}

    def keep(self, signature: tuple[Any, ...], report: dict[str, Any]) -> str:
        plan_id = uuid.uuid4().hex[:12]
        self._plans[plan_id] = (signature, report)
        while len(self._plans) > self.KEEP:
            del self._plans[next(iter(self._plans))]
        return plan_id

    def take(self, plan_id: str | None, signature: tuple[Any, ...]) -> dict[str, Any] | None:
        kept = self._plans.get(plan_id) if plan_id else None
        return kept[1] if kept is not None and kept[0] == signature else None


@dataclasses.dataclass
class _Attempt:
    """What a play request got to before it was refused: for its short run record (``dmpd.runs.Refusal``)."""

    run_id: str
    motion: Any = None  # the Motion, once loaded
    unknown: bool = False  # no such motion: not a play, no record
    report: dict[str, Any] | None = None  # the dry run's, once planned
    said: bool = False  # the refusal's error event was published already


async def play(
    key: str,
    payload: bytes,
    config: Config,
    store: MotionStore,
    gen: GeneratorSupervisor,
    event: EventFn,
    plans: Plans | None = None,
) -> dict[str, Any]:
    """A get on ``play``: the motion loaded from the library, handed to the generator, the run's reply.

    A request with a ``deadline`` (the client's CLOCK_REALTIME when it stops waiting) must start
    ``PLAY_REPLY_MARGIN`` before it: it becomes a CLOCK_MONOTONIC deadline here, checked before the motion is
    loaded, before it is handed over and by the generator on receipt; a play past it is refused (an error
    event says so too: the client is no longer there to read the reply).

    A play that parsed and names a motion in the library, refused before anything moved (not feasible,
    another run plays, late, FAULT, no generator), is said in an error event naming its ``run_id`` and
    leaves a short run record (outcome ``refused``, ``dmpd.runs``); a malformed request, a motion not in
    the library or a dry run leaves none."""
    req: PlayRequest = parse_play(key, decode_json(key, payload), config.workspace)
    attempt = _Attempt(uuid.uuid4().hex[:12])
    try:
        return await _play(key, req, attempt, config, store, gen, event, plans)
    except RequestError as e:
        if not req.dry_run and not attempt.unknown:
            await _refused(key, req, attempt, str(e), config, store, gen, event)
        raise


async def _play(
    key: str,
    req: PlayRequest,
    attempt: _Attempt,
    config: Config,
    store: MotionStore,
    gen: GeneratorSupervisor,
    event: EventFn,
    plans: Plans | None,
) -> dict[str, Any]:
    run_id = attempt.run_id
    start_by = _start_by(key, req, attempt, event)
    gen.require(key)
    # a FAULT is refused by the generator itself (the status here may be a quarter second old)
    try:
        motion = attempt.motion = await asyncio.to_thread(store.load, req.motion)
    except UnknownMotion:
        attempt.unknown = True
        raise RequestError(
            f"{key}: no motion named {req.motion!r}; `dmpctl list` shows the library"
        ) from None
    start: Any = req.start.tolist() if hasattr(req.start, "tolist") else req.start
    plans = plans if plans is not None else Plans()
    if await gen.arm_joints(ARM_JOINTS_WAIT) is None:  # just started: the controller's first reply is due
        raise RequestError(
            f"{key}: the arm's joints are not known (no reply from the robot within {ARM_JOINTS_WAIT:g} s); "
            "is the controller on and the link up? (dmpctl status)"
        )
    signature = _plan_signature(req, motion, start, gen.status)
    report = plans.take(req.plan_id, signature) if not req.trajectory else None
    reused = report is not None
    if report is None:
        report = await _dry_run(key, req, motion, start, config, gen)
    attempt.report = report
    if req.dry_run:
        plan_id = plans.keep(signature, report) if signature[-1] else None
        return {"motion": req.motion, "dry_run": True, "plan_id": plan_id, **report}
    if not report["feasible"]:
        reason = (
            f"{key}: {req.motion} not played: its plan is not feasible: {report['reason']} (nothing moved; "
            f"`dmpctl play {req.motion} --dry-run` shows the plan)"
        )
        event(
            "error", "play", reason, motion=req.motion, key=key, failure=report.get("failure"), run_id=run_id
        )
        attempt.said = True
        raise RequestError(reason)
    if start_by is not None and time.monotonic_ns() >= start_by:
        _refuse_late(key, req, (time.monotonic_ns() - start_by) / 1e9, attempt, event)
    plan = {
        "run_id": run_id,
        "motion": motion.to_dict(),
        "goal": None if req.goal is None else req.goal.tolist(),
        "tau": req.tau,
        "start": start,
        "queue": req.queue,
        "replace": req.replace,
        "by": req.by,
    }
    goal = plan["goal"] if plan["goal"] is not None else gen.status.get("pending_goal")
    tau = req.tau if req.tau is not None else motion.tau
    asked = f", asked by {req.by}" if req.by else ""
    event(  # before the generator has it: the run record's first word on the run
        "debug",
        "daemon",
        f"play {req.motion} accepted as run {run_id}{asked}: handed to the generator",
        run_id=run_id,
        motion=req.motion,
        plan_id=req.plan_id if reused else None,
        goal=goal if goal is not None else [float(v) for v in motion.g],  # (the goal the generator takes)
        tau=tau,
        expected_duration=report["duration_s"],
        queue=req.queue,
        replace=req.replace,
        by=req.by or None,
    )
    # the generator answers a refusal at once, a later start (queued, replacing) at once too, and reports a
    # run that starts now in its next status
    confirmed = await gen.play(key, plan, start_by)
    replaced = after = None
    if isinstance(confirmed, Accepted):
        replaced, after = confirmed.replaced, confirmed.after
        goal = confirmed.goal if confirmed.goal is not None else goal
    elif confirmed is not None and confirmed.fields.get("goal") is not None:
        goal = confirmed.fields["goal"]  # the goal it really plays to (a goal put while idle)
    text = f"playing {req.motion}"
    if replaced:
        text += f", replacing run {replaced} (stopped smoothly first)"
    elif after:
        text += f" after run {after} (queued)"
    if req.by:
        text += f", asked by {req.by}"
    event(
        "info",
        "play",
        text,
        run_id=run_id,
        motion=req.motion,
        tau=tau,
        goal=goal,
        replaced=replaced,
        by=req.by,
    )
    return {
        "run_id": run_id,
        "motion": req.motion,
        "tau": tau,
        "expected_duration": report["duration_s"],
        "goal": goal,
        "start": start,
        "plan": {k: report[k] for k in ("duration_s", "time_scale", "slowed", "from_moving") if k in report},
        "replaced": replaced,
        "queued_after": after,
        "by": req.by or None,
    }


async def _refused(
    key: str,
    req: PlayRequest,
    attempt: _Attempt,
    reason: str,
    config: Config,
    store: MotionStore,
    gen: GeneratorSupervisor,
    event: EventFn,
) -> None:
    """Say the refusal of a play (unless said already) and write its short run record (``runs.record``); a
    request for a motion not in the library is no play: nothing is said or written."""
    motion = attempt.motion
    if motion is None:  # refused before it was loaded (late, no generator): is it a play at all?
        try:
            motion = await asyncio.to_thread(store.load, req.motion)
        except (UnknownMotion, StoreError, OSError):
            return
    if not attempt.said:
        event("error", "play", reason, motion=req.motion, key=key, run_id=attempt.run_id, refused=True)
    if not config.runs.record:
        return
    report = attempt.report
    plan = None
    if report is not None:
        plan = {k: report.get(k) for k in ("feasible", "reason", "duration_s", "failure", "from_moving")}
    request = {
        "motion": req.motion,
        "goal": None if req.goal is None else req.goal.tolist(),
        "tau": req.tau,
        "start": req.start.tolist() if hasattr(req.start, "tolist") else req.start,
        "queue": req.queue,
        "replace": req.replace,
        "by": req.by or None,
        "plan_id": req.plan_id,
        "deadline": req.deadline,
    }
    refusal = Refusal(attempt.run_id, motion.to_dict(), request, reason, plan)
    try:
        await asyncio.to_thread(gen.runs.refused, refusal)
    except (OSError, ValueError) as e:  # a full disk: the refusal stands, its record is missing
        log.error("run record of refused run %s not written: %s", attempt.run_id, e)


PLAN_JOINTS_RESOLUTION = 6
"""Decimals (rad) to which the arm's joints must agree for a plan to be reused: 1 urad, a tenth of an encoder
pulse. The controller's joints of one and the same hold move in their last float32 bits (the hold's pose
goes over the wire in float32: after the first MOVE the joints of the home pose read 2e-8 rad instead of
0), which is the same plan; compared exactly, the play planned again (and a long one ran out of its get's
time)."""
PLAN_HOLD_RESOLUTION = 7
"""Decimals (m) to which the generator's hold must agree for a plan to be reused: 0.1 um, a tenth of the
wire's resolution."""


def _rounded(values: Any, decimals: int) -> Any:
    # (+ 0.0: a -0.0 is the same joint as 0.0, but not the same JSON)
    return None if values is None else [round(float(v), decimals) + 0.0 for v in values]


def _plan_signature(req: PlayRequest, motion: Any, start: Any, st: dict[str, Any]) -> tuple[Any, ...]:
    """What a plan depends on: the motion document, goal (or the pending one), tau, start, and the arm at
    rest where it was planned (its last element: False while it moves, when no plan is reused), its hold
    and joints to ``PLAN_HOLD_RESOLUTION`` and ``PLAN_JOINTS_RESOLUTION``."""
    arm = st.get("arm") or {}
    goal = req.goal.tolist() if req.goal is not None else st.get("pending_goal")
    at_rest = st.get("mode") in ("IDLE", "HOLD")
    hold = _rounded(st.get("x"), PLAN_HOLD_RESOLUTION)
    joints = _rounded(arm.get("joints"), PLAN_JOINTS_RESOLUTION)
    return (
        json.dumps(motion.to_dict(), sort_keys=True),
        json.dumps([goal, req.tau, start, hold, joints]),
        at_rest,
    )


async def _dry_run(
    key: str, req: PlayRequest, motion: Any, start: Any, config: Config, gen: GeneratorSupervisor
) -> dict[str, Any]:
    """The plan of this play from where the arm is (its joints as the generator last reported them), by the
    generator's own play code on a virtual clock in a worker thread (``dmpd.generator.dryrun``): never in the
    generator's hard-timed loop. A play while another runs (queue, replace) is planned from the arm's pose
    now, as if at rest (``from_moving``): where it really begins is not known yet."""
    from dmpd.generator.dryrun import dry_run

    st = gen.status
    joints = (st.get("arm") or {}).get("joints")
    goal = req.goal.tolist() if req.goal is not None else st.get("pending_goal")
    plan = {"motion": motion.to_dict(), "goal": goal, "tau": req.tau, "start": start}
    report = await asyncio.to_thread(
        dry_run, config, plan, joints, position=st.get("x"), trajectory=req.trajectory
    )
    report["from_moving"] = st.get("mode") not in ("IDLE", "HOLD", "FAULT")
    return report


def _start_by(key: str, req: PlayRequest, attempt: _Attempt, event: EventFn) -> int | None:
    """The CLOCK_MONOTONIC ns by which the play must start (None: the request has no deadline)."""
    if req.deadline is None:
        return None
    left = req.deadline - time.time() - PLAY_REPLY_MARGIN
    if left <= 0:
        _refuse_late(key, req, -left, attempt, event)
    return time.monotonic_ns() + round(left * 1e9)


def _refuse_late(key: str, req: PlayRequest, late: float, attempt: _Attempt, event: EventFn) -> None:
    reason = (
        f"{key}: {req.motion} not played: its deadline passed {late:.3f} s ago (the client gave up waiting, "
        "or its clock and this machine's disagree)"
    )
    event("error", "play", reason, motion=req.motion, key=key, run_id=attempt.run_id)
    attempt.said = True
    raise RequestError(reason)


IDENTIFY_MARGIN = 20.0
"""Seconds an ``arm/identify`` waits beyond the excitation's duration (approach-free; the fit after it)."""


async def identify_arm(
    key: str, payload: bytes, config: Config, gen: GeneratorSupervisor, event: EventFn
) -> dict[str, Any]:
    """A get on ``arm/identify``: a small move near the arm's pose (each axis ``step`` m, default 3 mm, out
    and back, within the workspace box and the limits: played like any motion), then the model its replies
    fit, in use and kept in the state directory once identified; a RequestError saying why not else."""
    from dmpd.learn import Demonstration, learn
    from dmpd.robot.identify import EXCITATION_STEP, ArmModel, disagreement, excitation

    value = decode_json(key, payload) if payload.strip() else {}
    if not isinstance(value, dict) or set(value) - {"step"}:
        raise RequestError(f'{key}: expected {{"step"?: metres}}, got {str(value)[:80]}')
    step = value.get("step", EXCITATION_STEP)
    if isinstance(step, bool) or not isinstance(step, int | float):
        raise RequestError(f"{key}: step: expected a number of metres, got {step!r}")
    gen.require(key)
    mode = gen.status.get("mode")
    if mode not in ("IDLE", "HOLD"):
        raise RequestError(f"{key}: the arm must be at rest to be identified (it is {mode}); stop or wait")
    x0 = gen.status.get("x")
    ws = config.workspace
    try:
        t, out, back = excitation(x0, ws.min, ws.max, float(step))
    except (TypeError, ValueError) as e:
        raise RequestError(f"{key}: {e}") from None
    # a fixed basis count: the automatic search costs seconds and a staircase needs no more
    try:
        way_out, way_back = await asyncio.to_thread(
            lambda: (
                learn(Demonstration(t, out), "arm-identify", n_bases=30),
                learn(Demonstration(t, back), "arm-identify-back", n_bases=30),
            )
        )
    except ValueError as e:
        raise RequestError(f"{key}: the move cannot be learned: {e}") from None
    run_id = uuid.uuid4().hex[:12]
    result = None
    for motion, queue in ((way_out, False), (way_back, True)):
        plan = {"run_id": f"{run_id}-{motion.name}", "motion": motion.to_dict(), "goal": None}
        await gen.play(key, {**plan, "tau": None, "start": None, "queue": queue})
        if result is None:
            # awaited from here: a fit of an earlier motion comes before the status confirming this one
            result = gen.next_arm_model()
    seconds = way_out.tau + way_back.tau
    event(
        "info", "arm", f"identifying the arm: {1000 * step:g} mm on each axis, {seconds:.1f} s", run_id=run_id
    )
    try:
        identified, not_kept = await asyncio.wait_for(result, seconds + IDENTIFY_MARGIN)
    except asyncio.TimeoutError:
        fault = gen.status.get("fault")
        why = f": FAULT: {fault}" if fault else ""
        raise RequestError(f"{key}: no model came within {seconds + IDENTIFY_MARGIN:g} s{why}") from None
    model = ArmModel.from_dict(identified.model)
    robot = config.robot
    configured = {"filter_ms": float(robot.filter_ms), "servo_lag": robot.servo_lag, "dead_time": 0.0}
    reply = {
        "run_id": run_id,
        "step": step,
        "model": model.summary(),
        "filter_ms": round(1000 * model.filter_time, 2),
        "servo_lag": model.servo_time,
        "dead_time": model.dead_time,
        "configured": configured,
        "configured_off": disagreement(configured, model),
        "in_use": identified.in_use,
        "kept": str(config.arm_model_path()) if not_kept is None else None,
    }
    if not model.identified:
        raise RequestError(f"{key}: the replies do not identify the arm: {model.reason}")
    if not identified.in_use:
        fault = gen.status.get("fault")
        raise RequestError(
            f"{key}: the move ended in FAULT ({fault}); its replies fit servo lag "
            f"{1000 * model.servo_time:.1f} ms, Mxt filter {1000 * model.filter_time:.1f} ms, dead time "
            f"{1000 * model.dead_time:.1f} ms, not taken"
        )
    if not_kept is not None:
        raise RequestError(f"{key}: identified and in use, but not kept: {not_kept}")
    event("info", "arm", "arm identified: " + ", ".join(f"{k} {v}" for k, v in model.summary().items()))
    return reply


def stop(key: str, gen: GeneratorSupervisor, event: EventFn) -> dict[str, Any]:
    """A get on ``stop``: a smooth stop, then hold (an info event names the run it stops, if one runs)."""
    gp = gen.require(key)
    run_id, motion = gen.status.get("run_id"), gen.status.get("motion")
    what = f"run {run_id} ({motion}) stops smoothly, then holds" if run_id else "nothing runs; the arm holds"
    event("info", "stop", f"{key}: stop asked: {what}", key=key, run_id=run_id)  # (said before it acts)
    gp.stop()
    return {"stopping": True, "mode": gen.status.get("mode")}


async def acknowledge(key: str, gen: GeneratorSupervisor, event: EventFn) -> dict[str, Any]:
    """Acknowledge a fault; the reply is the outcome: the mode after it, or an error with the reason the
    fault remains (the generator asks the robot first, see docs/generator.md)."""
    outcome = await gen.acknowledge(key, uuid.uuid4().hex[:12])
    if not outcome.ok:
        reason = outcome.reason
        event("error", "daemon", f"acknowledge: still FAULT ({reason})", fault=reason)
        raise RequestError(f"{key}: still FAULT: {reason}")
    cleared = outcome.cleared
    mode = outcome.mode
    event(
        "info",
        "daemon",
        f"fault acknowledged, now {mode}" if cleared else f"acknowledge: there was no fault ({mode})",
    )
    return {"acknowledged": True, "fault": cleared, "mode": mode}


def permission_denied(e: PermissionError) -> str:
    """A PermissionError as the operator can act on it: the path, and what the service's sandbox allows."""
    path = e.filename or "(unknown path)"
    return (
        f"permission denied: {path} (dmpd runs as uid {os.getuid()}; under systemd its sandbox lets it read "
        "the config and its state directory and write only there: put recordings under teach.recordings "
        "or the state directory, readable by the service)"
    )
